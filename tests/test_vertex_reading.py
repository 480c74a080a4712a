"""Reading a resampled suspect at its own vertices (issue 11 part 3).

``meshmark.alignment.closest`` locates points on the original surface;
``meshmark.extraction.vertex_readings`` reads the band there. The channel must find the
mark in a re-triangulated marked copy and stay a valid null for any other copy.
"""

from __future__ import annotations

import math

import numpy as np

import meshmark
from meshmark.alignment.closest import _closest_on_triangles, closest_points
from meshmark.detector import chip_statistic, false_alarm_bound
from meshmark.evaluation.attacks import noise, sqrt3_subdivision
from meshmark.extraction import sign_units, slot_amplitudes, slot_readings
from meshmark.keyed import keyed_signs
from meshmark.schemes import get_scheme, slot_layout
from meshmark.verification import align_suspect
from meshmark.watermark import spectral_frame

from .conftest import grid_mesh


def test_closest_point_on_a_triangle_matches_dense_sampling():
    rng = np.random.default_rng(0)
    A, B, C = rng.normal(size=(3, 3))
    P = 2.0 * rng.normal(size=(300, 3))
    bc = _closest_on_triangles(P, A[None], B[None], C[None])
    Q = bc @ np.stack([A, B, C])
    u, v = np.meshgrid(np.linspace(0, 1, 300), np.linspace(0, 1, 300))
    inside = u + v <= 1
    S = A + u[inside][:, None] * (B - A) + v[inside][:, None] * (C - A)
    brute = np.sqrt(((P[:, None] - S[None]) ** 2).sum(-1)).min(axis=1)
    assert np.abs(np.linalg.norm(P - Q, axis=1) - brute).max() < 1e-3
    assert bc.min() >= -1e-12 and np.allclose(bc.sum(axis=1), 1.0)


def test_closest_points_on_a_grid_are_the_vertical_projections():
    V, F = grid_mesh(12, seed=1)
    V[:, 2] = 0.0
    rng = np.random.default_rng(2)
    X = np.c_[rng.uniform(0.05, 0.95, (80, 2)), rng.normal(size=80)]
    face, bary, P = closest_points(V, F, X)
    assert np.allclose(P[:, :2], X[:, :2]) and np.allclose(P[:, 2], 0.0)
    assert np.allclose((bary[:, :, None] * V[F[face]]).sum(axis=1), P)


def _resampled_readings(V, F, Vs, Fs, key, frame):
    sch = get_scheme(key.scheme)
    V_hat, missing, info, resampled = align_suspect(V, F, V_suspect=Vs, F_suspect=Fs)
    assert info["method"] == "icp+remesh" and resampled is not None
    return sch, slot_readings(sch, key, V, F, V_hat, missing, frame, tangential=False,
                              resampled=resampled)


def test_a_retriangulated_marked_copy_is_read_at_its_own_vertices():
    V, F = grid_mesh(30, seed=3)
    V_w, key = meshmark.embed(V, F, seed=1, patch_size=200, bits=16)
    frame = spectral_frame(V, F, key.labels, get_scheme(key.scheme), key.band)
    Vs, Fs = sqrt3_subdivision(V_w, F, None, 0)
    sch, rd = _resampled_readings(V, F, Vs, Fs, key, frame)
    assert len(rd) == 2  # normal rays, then the suspect's vertices
    layout = slot_layout(sch, [b.B.shape[1] for b in frame.bases], key.bits, key.seed)
    T_vertices = chip_statistic(*sign_units(sch, layout, key.watermark,
                                            slot_amplitudes([rd[1]])))
    assert T_vertices > 8.0
    assert meshmark.verify(V, F, Vs, Fs, key).present


def test_vertex_channel_keeps_the_null_calibrated():
    """Random keys over the readings of unmarked and other-key copies, resampled."""
    V, F = grid_mesh(30, seed=3)
    _, key = meshmark.embed(V, F, seed=1, patch_size=200)
    V_b, _ = meshmark.embed(V, F, seed=2, patch_size=200)
    frame = spectral_frame(V, F, key.labels, get_scheme(key.scheme), key.band)
    sizes = [b.B.shape[1] for b in frame.bases]
    lg = []
    for Vh in (V, noise(V_b, F, 0.1, 1)[0]):
        Vs, Fs = sqrt3_subdivision(Vh, F, None, 0)
        sch, rd = _resampled_readings(V, F, Vs, Fs, key, frame)
        amps = slot_amplitudes(rd)
        for i in range(500):
            seed = 50_000 + i
            layout = slot_layout(sch, sizes, key.bits, seed)
            W = keyed_signs(seed, "watermark", key.bits)
            lg.append(false_alarm_bound(chip_statistic(*sign_units(sch, layout, W,
                                                                   amps)))[1])
    lg = np.asarray(lg)
    for p in (1e-1, 1e-2):
        frac = float((lg <= math.log10(p)).mean())
        assert frac <= p + 3.0 * math.sqrt(p * (1 - p) / len(lg)), (p, frac)
    assert int((lg <= -6.0).sum()) == 0


def test_smoothed_then_resampled_copy_is_read_at_its_source_points(monkeypatch):
    """The paper's table-5 attack on elephant (umbrella ×8, then 30 % simplification):
    the smoothing drifts vertices along the surface, and the reading locates each
    suspect vertex where the fitted host motion says it came from (SOURCE_ITERATIONS).
    Without that, the drift times the host's gradient swamps the mark (T ≈ 3)."""
    import meshmark.extraction as extraction
    from meshlab_filters.attacks import run_attack
    from meshmark.formats import load_mesh

    from .conftest import shared_mesh

    m = load_mesh(shared_mesh("elephant.obj"))
    V, F = m.V, m.F
    V_w, key = meshmark.embed(V, F, seed=1)
    frame = spectral_frame(V, F, key.labels, get_scheme(key.scheme), key.band)
    Vs, Fs = run_attack("smooth_then_simplify", V_w, F, (8, 30), seed=0)
    T = {}
    for iterations in (0, extraction.SOURCE_ITERATIONS):
        monkeypatch.setattr(extraction, "SOURCE_ITERATIONS", iterations)
        sch, rd = _resampled_readings(V, F, Vs, Fs, key, frame)
        layout = slot_layout(sch, [b.B.shape[1] for b in frame.bases], key.bits, key.seed)
        T[iterations] = chip_statistic(*sign_units(sch, layout, key.watermark,
                                                   slot_amplitudes([rd[1]])))
    assert T[extraction.SOURCE_ITERATIONS] > 2.0 * T[0], T
    assert T[extraction.SOURCE_ITERATIONS] > 5.26, T


def test_cotangent_smoothing_operator_is_meshlabs_step():
    """One step of MeshLab's cotangent Laplacian, boundary rule included (a grid is open)."""
    import pymeshlab

    from meshmark.mesh import boundary_edges, cotangent_smoothing_operator

    V, F = grid_mesh(14, seed=4)
    assert len(boundary_edges(F)) > 0
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
    ms.apply_filter("apply_coord_laplacian_smoothing", stepsmoothnum=1)
    expected = ms.current_mesh().vertex_matrix()
    got = cotangent_smoothing_operator(V, F) @ V
    # MeshLab computes the angles in single precision: agreement to 1e-5 of the motion
    assert np.abs(got - expected).max() < 1e-5 * np.abs(expected - V).max()
    assert np.abs(got - V).max() > 1e-3  # it does move the grid


def test_decimated_then_smoothed_copy_is_read_with_the_suspects_own_smoothing(monkeypatch):
    """Decimate to 50 %, 3 steps of MeshLab's cotangent Laplacian, rotate and scale, on
    fandisk: the smoothing runs on the decimated mesh's own neighbourhoods, which the
    original's operators do not span (T ≈ 3.8, absent, without the suspect's families)."""
    import meshmark.compensation as compensation
    from meshlab_filters.attacks import run_attack
    from meshmark.formats import load_mesh

    from .conftest import shared_mesh

    m = load_mesh(shared_mesh("fandisk.obj"))
    V, F = m.V, m.F
    V_w, key = meshmark.embed(V, F, seed=1)
    Vs, Fs = run_attack("decimate_smooth_pose", V_w, F, (50, 3), seed=0)
    T = {}
    for depth in (0, compensation.SUSPECT_DEPTH):
        monkeypatch.setattr(compensation, "SUSPECT_DEPTH", depth)
        T[depth] = meshmark.verify(V, F, Vs, Fs, key).statistic
    assert T[compensation.SUSPECT_DEPTH] > 2.0 * T[0], T
    assert T[compensation.SUSPECT_DEPTH] > 5.26, T


def test_a_resampled_copy_with_bandless_sub_meshes_is_read():
    """Sub-meshes made of many tiny parts have no band (ogre has five): the vertex
    reading skips them instead of dividing by their zero slot count."""
    V, F = grid_mesh(30, seed=3)
    rng = np.random.default_rng(0)
    k = 300  # separate small triangles beside the grid
    c = np.c_[rng.uniform(1.2, 2.0, (k, 2)), np.zeros(k)]
    idx = np.arange(k)
    V2 = np.concatenate([V, c, c + [0.01, 0, 0], c + [0, 0.01, 0.002]])
    F2 = np.concatenate([F, len(V) + np.stack([idx, idx + k, idx + 2 * k], 1)])
    V_w, key = meshmark.embed(V2, F2, seed=1, patch_size=200)
    frame = spectral_frame(V2, F2, key.labels, get_scheme(key.scheme), key.band)
    assert any(b.B.shape[1] == 0 for b in frame.bases)
    Vs, Fs = sqrt3_subdivision(V_w, F2, None, 0)
    r = meshmark.verify(V2, F2, Vs, Fs, key)
    assert r.registration["method"] == "icp+remesh" and r.present
