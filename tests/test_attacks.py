"""Attacks of SPEC §4 (meshmark.evaluation.attacks, meshlab_filters.attacks) do what they claim.

Checked numerically on the real cow (2,903 vertices, 5,804 faces), loaded with pymeshlab.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pymeshlab
import pytest
from scipy.spatial import cKDTree

from meshlab_filters import attacks as ml
from meshmark.errors import MeshmarkError
from meshmark.evaluation import attacks as A
from meshmark.mesh import adjacency

MESHES = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"


def _load(name: str) -> tuple[np.ndarray, np.ndarray]:
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(MESHES / name))
    m = ms.current_mesh()
    return (np.array(m.vertex_matrix(), dtype=np.float64),
            np.array(m.face_matrix(), dtype=np.int64))


@pytest.fixture(scope="module")
def cow() -> tuple[np.ndarray, np.ndarray]:
    V, F = _load("cow.obj")
    V.flags.writeable = False  # any in-place change by an attack raises
    F.flags.writeable = False
    return V, F


@pytest.fixture(scope="module")
def small(cow) -> tuple[np.ndarray, np.ndarray]:
    """A ~290-vertex piece of the cow (for the dense spectral tests)."""
    V, F = A.cropping(*cow, 90, 3)
    V, F = V[np.unique(F)], np.searchsorted(np.unique(F), F)  # drop isolated vertices
    V.flags.writeable = False
    F.flags.writeable = False
    return V, F


def _with_unreferenced(V: np.ndarray, F: np.ndarray, k: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """The mesh plus k unreferenced vertices far from it, appended at the end."""
    extra = V.max(axis=0) + 3.0 + np.arange(3 * k, dtype=float).reshape(k, 3)
    return np.vstack([V, extra]), F.copy()


def _roughness(V: np.ndarray, F: np.ndarray) -> float:
    """Mean distance of a vertex to the centroid of its 1-ring neighbours."""
    Adj = adjacency(F, len(V))
    deg = np.asarray(Adj.sum(axis=1)).ravel()
    has = deg > 0
    return float(np.linalg.norm((Adj @ V)[has] / deg[has, None] - V[has], axis=1).mean())


def _volume(V: np.ndarray, F: np.ndarray) -> float:
    """Six times the signed volume enclosed by the triangles (sign = orientation)."""
    return float(np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum())


def _triangles(V: np.ndarray, F: np.ndarray) -> set[tuple]:
    """Faces as coordinate triples, rotated so the lexicographically smallest corner is
    first (a cyclic rotation: orientation kept)."""
    out = set()
    for tri in V[F]:
        corners = [tuple(p) for p in tri]
        i = min(range(3), key=lambda j: corners[j])
        out.add(tuple(corners[i:] + corners[:i]))
    return out


# --------------------------------------------------------------------------- noise


def test_noise_offsets_stay_within_amplitude_bound(cow):
    V, F = cow
    level = 0.5
    V2, F2 = A.noise(V, F, level, seed=1)
    bound = level / 100 * A.dbar(V, F)
    d = np.abs(V2 - V)
    assert d.max() <= bound * (1 + 1e-12)
    assert d.max() > 0.95 * bound  # uniform over the whole interval, not a smaller one
    assert np.array_equal(F2, F)


def test_noise_is_seeded(cow):
    V, F = cow
    a, _ = A.noise(V, F, 0.3, seed=5)
    b, _ = A.noise(V, F, 0.3, seed=5)
    c, _ = A.noise(V, F, 0.3, seed=6)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


def test_gaussian_noise_std_is_level_times_dbar(cow):
    V, F = cow
    V2, _ = A.gaussian_noise(V, F, 0.01, seed=2)
    std = (V2 - V).std()
    assert std == pytest.approx(0.01 * A.dbar(V, F), rel=0.05)
    assert np.array_equal(A.gaussian_noise(V, F, 0.01, seed=2)[0], V2)
    assert not np.allclose(A.gaussian_noise(V, F, 0.01, seed=3)[0], V2)


# --------------------------------------------------------------------------- smoothing


@pytest.mark.parametrize("attack", [A.smoothing, A.umbrella_smoothing])
def test_smoothing_reduces_roughness_and_zero_iterations_is_identity(cow, attack):
    V, F = cow
    V0, F0 = attack(V, F, 0, 0)
    assert np.array_equal(V0, V) and np.array_equal(F0, F)
    r0 = _roughness(V, F)
    r5 = _roughness(attack(V, F, 5, 0)[0], F)
    r10 = _roughness(attack(V, F, 10, 0)[0], F)
    assert r10 < r5 < 0.9 * r0


def test_smoothing_step_is_lambda_times_umbrella(cow):
    V, F = cow
    one, _ = A.smoothing(V, F, 1, 0)
    umbrella, _ = A.umbrella_smoothing(V, F, 1, 0)
    np.testing.assert_allclose(one - V, 0.1 * (umbrella - V), atol=1e-12)


def test_unreferenced_vertices_stay_put_and_change_nothing_else(cow):
    V, F = cow
    Vu, Fu = _with_unreferenced(V, F)
    m = len(V)
    for name, level in [("smoothing", 10), ("umbrella_smoothing", 10), ("quantization", 8),
                        ("noise", 0.5), ("gaussian_noise", 0.01)]:
        fn = A.ATTACKS[name].function
        out, _ = fn(Vu, Fu, level, 4)
        assert np.array_equal(out[m:], Vu[m:]), name
        np.testing.assert_allclose(out[:m], fn(V, F, level, 4)[0], atol=1e-12, err_msg=name)


# --------------------------------------------------------------------------- quantization


@pytest.mark.parametrize("bits", [7, 4])
def test_quantization_gives_at_most_2_to_R_values_per_axis(cow, bits):
    V, F = cow
    V2, _ = A.quantization(V, F, bits, 0)
    step = (V.max(axis=0) - V.min(axis=0)) / (2**bits - 1)
    for axis in range(3):
        assert len(np.unique(V2[:, axis])) <= 2**bits
    assert np.all(np.abs(V2 - V) <= step / 2 * (1 + 1e-9))


# --------------------------------------------------------------------------- transforms


def test_similarity_preserves_distance_ratios_and_is_seeded(cow):
    V, F = cow
    V2, F2 = A.similarity(V, F, None, seed=11)
    rng = np.random.default_rng(0)
    i, j = rng.integers(0, len(V), size=(2, 500))
    d0 = np.linalg.norm(V[i] - V[j], axis=1)
    d1 = np.linalg.norm(V2[i] - V2[j], axis=1)
    ok = d0 > 0
    ratio = d1[ok] / d0[ok]
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-9)
    assert 0.1 <= ratio[0] <= 10
    assert np.array_equal(F2, F)
    assert np.array_equal(A.similarity(V, F, None, seed=11)[0], V2)
    assert not np.allclose(A.similarity(V, F, None, seed=12)[0], V2)
    # orientation kept (a rotation, not a reflection): signed volume scales by s³ > 0
    assert _volume(V2, F) / _volume(V, F) == pytest.approx(ratio[0] ** 3, rel=1e-6)


def test_anisotropic_matches_closed_form(cow):
    V, F = cow
    V2, F2 = A.anisotropic(V, F, None, 0)
    c, s = math.cos(math.radians(20)), math.sin(math.radians(20))
    x, y, z = V[:, 0], V[:, 1], 2 * V[:, 2]
    expected = np.stack([c * x + s * z, y, -s * x + c * z], axis=1)
    np.testing.assert_allclose(V2, expected, atol=1e-12)
    assert np.array_equal(F2, F)


# --------------------------------------------------------------------------- topology


@pytest.mark.parametrize("level", [10, 30, 50])
def test_cropping_removes_level_percent_beyond_a_plane_with_valid_faces(cow, level):
    V, F = cow
    V2, F2 = A.cropping(V, F, level, seed=7)
    assert len(V) - len(V2) == round(level / 100 * len(V))
    assert F2.min() >= 0 and F2.max() < len(V2)
    assert _triangles(V2, F2) <= _triangles(V, F)  # every kept face is an original face
    kept = {tuple(p) for p in V2}
    removed = np.array([p for p in V if tuple(p) not in kept])
    n = A._random_unit_vector(np.random.default_rng(7))
    assert (V2 @ n).max() <= (removed @ n).min()  # a plane separates them
    # only faces touching a removed vertex went
    survivors = sum(all(tuple(p) in kept for p in tri) for tri in V[F])
    assert survivors == len(F2)


def test_reordering_is_a_permutation_of_vertices_and_faces(cow):
    V, F = cow
    V2, F2 = A.reordering(V, F, None, seed=3)
    assert not np.array_equal(V2, V) and not np.array_equal(F2, F)
    assert sorted(map(tuple, V2)) == sorted(map(tuple, V))
    assert len(F2) == len(F)
    assert _triangles(V2, F2) == _triangles(V, F)
    assert np.array_equal(A.reordering(V, F, None, seed=3)[1], F2)


# --------------------------------------------------------------------------- spectral


def test_spectral_compression_full_basis_reproduces_the_mesh(small):
    V, F = small
    n = len(V)
    assert np.array_equal(A.spectral_compression(V, F, n, 0)[0], V)
    Adj = adjacency(F, n)
    L = np.diag(np.asarray(Adj.sum(axis=1)).ravel()) - Adj.toarray()
    B = A._smallest_eigenvectors(A.sp.csr_matrix(L), n)
    np.testing.assert_allclose(B @ (B.T @ V), V, atol=1e-9)


def test_spectral_compression_small_r_is_smooth_and_error_falls_with_r(small):
    V, F = small
    errors = []
    for r in (10, 50, 150):
        Vr, Fr = A.spectral_compression(V, F, r, 0)
        assert np.array_equal(Fr, F)
        errors.append(np.linalg.norm(Vr - V))
    assert errors[0] > errors[1] > errors[2] > 0
    assert _roughness(A.spectral_compression(V, F, 10, 0)[0], F) < 0.5 * _roughness(V, F)


def test_spectral_compression_sparse_path_equals_dense(small, monkeypatch):
    V, F = small
    dense, _ = A.spectral_compression(V, F, 30, 0)
    monkeypatch.setattr(A, "DENSE_EIGH_MAX_VERTICES", 0)
    monkeypatch.setattr(A, "_BASIS_CACHE", {})  # else the dense basis is reused
    sparse, _ = A.spectral_compression(V, F, 30, 0)
    np.testing.assert_allclose(sparse, dense, atol=1e-7 * np.abs(V).max())


def test_spectral_compression_serves_a_smaller_r_from_the_memoised_basis(small, monkeypatch):
    V, F = small
    monkeypatch.setattr(A, "DENSE_EIGH_MAX_VERTICES", 0)
    monkeypatch.setattr(A, "_BASIS_CACHE", {})
    fresh, _ = A.spectral_compression(V, F, 20, 0)
    A.spectral_compression(V, F, 60, 0)  # memoises a 60-column basis
    calls = []
    real_eigsh = A.spla.eigsh
    monkeypatch.setattr(A.spla, "eigsh", lambda *a, **k: calls.append(k) or real_eigsh(*a, **k))
    sliced, _ = A.spectral_compression(V, F, 20, 0)
    assert calls == []  # no new solve
    np.testing.assert_allclose(sliced, fresh, atol=1e-7 * np.abs(V).max())
    # another connectivity is solved afresh
    A.spectral_compression(V, F[::-1][:-1], 20, 0)
    assert len(calls) == 1


def test_spectral_compression_refuses_huge_r_on_a_big_mesh(monkeypatch, small):
    monkeypatch.setattr(A, "DENSE_EIGH_MAX_VERTICES", 10)
    monkeypatch.setattr(A, "DENSE_EIGH_HARD_LIMIT", 50)
    monkeypatch.setattr(A, "SPARSE_EIGSH_MAX_R", 20)
    with pytest.raises(MeshmarkError, match="simplify the mesh first"):
        A.spectral_compression(*small, 40, 0)


# --------------------------------------------------------------------------- MeshLab


@pytest.mark.parametrize("level", [10, 50, 90])
def test_simplification_removes_the_requested_fraction_of_faces(cow, level):
    V, F = cow
    V2, F2 = ml.simplification(V, F, level, 0)
    assert abs((1 - len(F2) / len(F)) - level / 100) <= 0.02
    assert F2.min() >= 0 and F2.max() < len(V2)


@pytest.mark.parametrize("kind,factor", [("midpoint", 4), ("loop", 4), ("butterfly", 4),
                                         ("ls3_loop", 4), ("sqrt3", 3)])
def test_subdivision_multiplies_the_face_count(cow, kind, factor):
    V, F = cow
    V2, F2 = ml.subdivision(V, F, kind, 0)
    assert len(F2) == pytest.approx(factor * len(F), rel=0.01)
    assert len(V2) > len(V)


def test_sqrt3_subdivision_gives_a_closed_consistently_oriented_mesh(cow):
    V, F = cow
    V2, F2 = A.sqrt3_subdivision(V, F, None, 0)
    assert len(F2) == 3 * len(F) and len(V2) == len(V) + len(F)
    directed = np.concatenate([F2[:, [0, 1]], F2[:, [1, 2]], F2[:, [2, 0]]])
    _, counts = np.unique(directed, axis=0, return_counts=True)
    assert counts.max() == 1  # each directed edge once: consistent orientation
    und = np.sort(directed, axis=1)
    _, counts = np.unique(und, axis=0, return_counts=True)
    assert np.all(counts == 2)  # the closed cow stays closed
    np.testing.assert_allclose(V2[len(V):], V[F].mean(axis=1))


def test_retopology_moves_every_vertex_within_a_small_hausdorff_distance(cow):
    V, F = cow
    V2, F2 = ml.retopology(V, F, 1.0, 0)
    d, _ = cKDTree(V).query(V2)
    assert np.count_nonzero(d < 1e-9) <= 1  # cow's non-manifold vertex 253 cannot move
    assert len(V2) != len(V)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V2, face_matrix=F2.astype(np.int32)))
    h = [ms.get_hausdorff_distance(sampledmesh=a, targetmesh=b, samplevert=True,
                                   sampleface=True, samplenum=10000) for a, b in [(0, 1), (1, 0)]]
    edge = ml.mean_edge_length(V, F)
    assert max(x["max"] for x in h) < 1.5 * edge
    assert max(x["RMS"] for x in h) < 0.2 * edge


# --------------------------------------------------------------------------- combinations


def test_smooth_then_crop_is_smoothing_followed_by_cropping(cow):
    V, F = cow
    V2, F2 = A.smooth_then_crop(V, F, (8, 10.7), seed=2)
    S, _ = A.umbrella_smoothing(V, F, 8, 0)
    expected = A.cropping(S, F, 10.7, seed=2)
    assert np.array_equal(V2, expected[0]) and np.array_equal(F2, expected[1])
    assert np.array_equal(A.smooth_then_crop(V, F, "8,10.7", seed=2)[0], V2)


def test_noise_then_simplify_keeps_80_percent_of_faces(cow):
    V, F = cow
    V2, F2 = ml.noise_then_simplify(V, F, (0.0025, 20), seed=1)
    assert len(F2) / len(F) == pytest.approx(0.8, abs=0.02)


def test_decimate_smooth_pose_decimates_smooths_and_reposes(cow):
    V, F = cow
    V2, F2 = ml.decimate_smooth_pose(V, F, (50, 3), seed=4)
    assert len(F2) / len(F) == pytest.approx(0.5, abs=0.02)
    V_dec, F_dec = ml.simplification(V, F, 50)
    np.testing.assert_array_equal(F2, F_dec)  # faces of the decimation, positions moved
    # undo the similarity: what is left is the smoothing, which shrinks the copy a little
    _, V_back = _procrustes(V2, V_dec)
    moved = np.linalg.norm(V_back - V_dec, axis=1)
    diag = np.linalg.norm(np.ptp(V, axis=0))
    assert 1e-4 * diag < np.median(moved) < 2e-2 * diag
    V0, _ = ml.decimate_smooth_pose(V, F, (50, 0), seed=4)  # no smoothing: a pure pose
    assert np.allclose(_procrustes(V0, V_dec)[1], V_dec, atol=1e-9 * diag)
    with pytest.raises(MeshmarkError, match="count"):
        ml.decimate_smooth_pose(V, F, (50, 2.5))


def _procrustes(A: np.ndarray, B: np.ndarray) -> tuple[float, np.ndarray]:
    """Best similarity of A onto B (same rows): (scale, A mapped)."""
    a, b = A - A.mean(0), B - B.mean(0)
    U, S, Wt = np.linalg.svd(a.T @ b)
    R = U @ Wt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Wt
    s = S.sum() / (a ** 2).sum()
    return s, s * a @ R + B.mean(0)


# --------------------------------------------------------------------------- tables


def test_attack_levels_cover_spec_section_4():
    L = ml.ATTACK_LEVELS
    assert L["noise"] == [0.05, 0.10, 0.30, 0.50]
    assert L["smoothing"] == [5, 10, 30, 50]
    assert L["quantization"] == [11, 10, 9, 8, 7]
    assert L["simplification"] == [10, 30, 50, 70, 90, 95]
    assert {"midpoint", "loop", "sqrt3"} <= set(L["subdivision"])
    assert L["cropping"] == [10, 30, 50]
    for name in ["similarity", "reordering", "umbrella_smoothing", "spectral_compression",
                 "gaussian_noise", "anisotropic", "smooth_then_crop", "noise_then_simplify",
                 "retopology"]:
        assert L[name], name


def test_every_attack_at_every_level_returns_a_valid_mesh_and_spares_its_input(small):
    V, F = small  # read-only arrays: an in-place write would raise
    for name, levels in ml.ATTACK_LEVELS.items():
        for level in levels:
            V2, F2 = ml.run_attack(name, V, F, level, seed=1)
            assert V2.dtype == np.float64 and V2.ndim == 2 and V2.shape[1] == 3, name
            assert F2.dtype == np.int64 and F2.ndim == 2 and F2.shape[1] == 3, name
            assert np.all(np.isfinite(V2)), name
            assert len(F2) and F2.min() >= 0 and F2.max() < len(V2), (name, level)


def test_run_attack_rejects_unknown_names_and_levels(cow):
    V, F = cow
    with pytest.raises(MeshmarkError, match="valid attacks: .*noise"):
        ml.run_attack("sharpen", V, F)
    with pytest.raises(MeshmarkError, match="valid kinds: midpoint"):
        ml.run_attack("subdivision", V, F, "cubic")
    with pytest.raises(MeshmarkError):
        ml.run_attack("smoothing", V, F, 2.5)
    with pytest.raises(MeshmarkError):
        ml.run_attack("cropping", V, F, 100)
    with pytest.raises(MeshmarkError):
        ml.run_attack("noise", V, F, "loud")


def test_parse_level_follows_the_attack_level_type():
    assert ml.parse_level("smoothing", "10") == 10
    assert ml.parse_level("noise", "0.3") == 0.3
    assert ml.parse_level("subdivision", "loop") == "loop"
    assert ml.parse_level("smooth_then_crop", "7,10") == (7.0, 10.0)
    assert ml.parse_level("noise", None) is None
    with pytest.raises(MeshmarkError):
        ml.parse_level("smoothing", "1.5")
    with pytest.raises(MeshmarkError):
        ml.parse_level("reordering", "3")


# --------------------------------------------------------------------------- command line


def test_cli_attack_writes_the_attacked_mesh(tmp_path):
    pytest.importorskip("meshlab_filters.io")
    from meshlab_filters.cli import main
    from meshlab_filters.io import load_mesh

    out = tmp_path / "cow_noisy.ply"
    assert main(["attack", "noise", str(MESHES / "cow.obj"), str(out), "--level", "0.5",
                 "--seed", "3"]) == 0
    V, F = _load("cow.obj")
    got = load_mesh(out)
    assert len(got.F) == len(F)
    expected, _ = A.noise(V, F, 0.5, 3)
    np.testing.assert_allclose(got.V, expected, rtol=0, atol=1e-6 * np.abs(V).max())
    assert main(["attack", "noise", str(MESHES / "cow.obj"), str(out)]) == 2  # exists
    assert main(["attack", "noise", str(MESHES / "cow.obj"), str(out), "--force"]) == 0


def test_cli_attack_unknown_name_is_a_one_line_error(tmp_path, capsys):
    from meshlab_filters.cli import main

    assert main(["attack", "sharpen", str(MESHES / "cow.obj"), str(tmp_path / "x.obj")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "valid attacks" in err[0]
    assert not (tmp_path / "x.obj").exists()
