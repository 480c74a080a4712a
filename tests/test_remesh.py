"""meshmark.alignment.remesh: resampling an aligned suspect on the original's connectivity."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

import meshmark.alignment.remesh as remesh
from meshmark.alignment.remesh import mean_edge_length, remesh_onto
from meshmark.errors import MeshError
from meshmark.mesh import vertex_normals

pymeshlab = pytest.importorskip("pymeshlab")

MESHES = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"


def _load(name: str) -> tuple[np.ndarray, np.ndarray]:
    path = MESHES / name
    if not path.exists():
        pytest.skip(f"shared mesh {path} is not available")
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(path))
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)


def _simplify(V: np.ndarray, F: np.ndarray, removed: float) -> tuple[np.ndarray, np.ndarray]:
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F))
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=int(len(F) * (1 - removed)))
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)


def _crop(V: np.ndarray, F: np.ndarray, fraction: float, axis) -> tuple[np.ndarray,
                                                                      np.ndarray, np.ndarray]:
    d = V @ (np.asarray(axis, float) / np.linalg.norm(axis))
    keep_v = d <= np.quantile(d, 1 - fraction)
    F2 = F[keep_v[F].all(1)]
    used = np.unique(F2)
    remap = np.full(len(V), -1)
    remap[used] = np.arange(len(used))
    return V[used], remap[F2], used


@pytest.fixture(scope="module")
def cow():
    return _load("cow.obj")


@pytest.fixture(scope="module")
def maxplanck():
    return _load("decimated-max.obj")


def test_same_connectivity_is_exact(cow):
    V, F = cow
    V_hat, missing = remesh_onto(V, F, V_suspect=V.copy(), F_suspect=F.copy())
    assert np.array_equal(V_hat, V) and not missing.any()


def test_same_connectivity_returns_suspect_positions(cow):
    # The paper's "same connectivity" case: tangential motion is kept, not projected out.
    V, F = cow
    Vs = V + np.random.default_rng(0).normal(scale=1e-3, size=V.shape)
    V_hat, missing = remesh_onto(V, F, V_suspect=Vs, F_suspect=F)
    assert np.array_equal(V_hat, Vs) and not missing.any()


def test_unattacked_general_path_is_exact(cow):
    V, F = cow
    Fs = F[np.random.default_rng(3).permutation(len(F))][:, [1, 2, 0]]
    V_hat, missing = remesh_onto(V, F, V_suspect=V, F_suspect=Fs)
    assert not missing.any()
    assert np.abs(V_hat - V).max() < 1e-12


def test_unreferenced_vertices_keep_position():
    V, F = _load("stanford-bunny.obj")
    ref = np.zeros(len(V), bool)
    ref[F.ravel()] = True
    assert (~ref).sum() == 1113
    Vs, Fs = _simplify(V, F, 0.5)
    V_hat, missing = remesh_onto(V, F, V_suspect=Vs, F_suspect=Fs)
    assert not missing[~ref].any()
    assert np.array_equal(V_hat[~ref], V[~ref])
    assert missing[ref].mean() < 0.01


def test_simplified_suspect_close_to_surface(maxplanck):
    V, F = maxplanck
    h = mean_edge_length(V, F)
    Vs, Fs = _simplify(V, F, 0.9)
    V_hat, missing = remesh_onto(V, F, V_suspect=Vs, F_suspect=Fs)
    assert missing.mean() < 0.02
    moved = np.linalg.norm(V_hat - V, axis=1)[~missing]
    assert np.median(moved) < 0.1 * h and moved.max() <= 4 * h + 1e-12
    # every placed vertex lies on the suspect surface (checked against dense samples of it)
    rng = np.random.default_rng(0)
    A, B, C = Vs[Fs[:, 0]], Vs[Fs[:, 1]], Vs[Fs[:, 2]]
    f = rng.integers(0, len(Fs), 400_000)
    r1, r2 = rng.random((2, len(f)))
    flip = r1 + r2 > 1
    r1[flip], r2[flip] = 1 - r1[flip], 1 - r2[flip]
    P = A[f] + r1[:, None] * (B[f] - A[f]) + r2[:, None] * (C[f] - A[f])
    d, _ = cKDTree(P).query(V_hat[~missing])
    assert np.median(d) < 0.1 * h
    # and placed vertices moved along their normals
    N = vertex_normals(V, F)[~missing]
    D = (V_hat - V)[~missing]
    tangential = np.linalg.norm(D - (D * N).sum(1)[:, None] * N, axis=1)
    assert tangential.max() < 1e-9 * max(h, 1.0)


def test_crop_marks_cropped_vertices_missing(cow):
    V, F = cow
    Vc, Fc, kept = _crop(V, F, 0.3, (1, 0, 0))
    V_hat, missing = remesh_onto(V, F, V_suspect=Vc, F_suspect=Fc)
    cropped = np.ones(len(V), bool)
    cropped[kept] = False
    assert not missing[kept].any()
    assert np.abs(V_hat[kept] - V[kept]).max() < 1e-12
    assert missing[cropped].mean() > 0.9
    assert np.array_equal(V_hat[missing], V[missing])


def test_max_distance_bounds_the_search(cow):
    V, F = cow
    h = mean_edge_length(V, F)
    N = vertex_normals(V, F)
    Vs = V + 2 * h * N  # an inflated copy: every line crosses it ~2h away
    Fs = F[::-1].copy()
    _, missing_near = remesh_onto(V, F, V_suspect=Vs, F_suspect=Fs)
    _, missing_far = remesh_onto(V, F, V_suspect=Vs, F_suspect=Fs, max_distance=0.5 * h)
    assert missing_near.mean() < 0.05
    assert missing_far.mean() > 0.95
    shifted = V + 100 * h
    _, missing_all = remesh_onto(V, F, V_suspect=shifted, F_suspect=Fs)
    assert missing_all.all()


def test_rays_are_batched(cow, monkeypatch):
    # The crossing test runs on (vertices, candidates) arrays, not once per vertex.
    V, F = cow
    calls = []
    real = remesh._line_hits

    def counting(O, D, T):
        calls.append(len(O))
        return real(O, D, T)

    monkeypatch.setattr(remesh, "_line_hits", counting)
    Vs, Fs = _simplify(V, F, 0.5)
    remesh_onto(V, F, V_suspect=Vs, F_suspect=Fs)
    assert 1 <= len(calls) <= 10 and max(calls) > 1000


def test_explicit_normals_and_bad_shapes(cow):
    V, F = cow
    Fs = F[::-1].copy()
    N = vertex_normals(V, F) * 3.0  # non-unit directions are accepted
    V_hat, missing = remesh_onto(V, F, V_suspect=V, F_suspect=Fs, normals=N)
    assert not missing.any() and np.abs(V_hat - V).max() < 1e-12
    with pytest.raises(MeshError):
        remesh_onto(V, F, V_suspect=V, F_suspect=Fs, normals=N[:10])
    with pytest.raises(MeshError):
        remesh_onto(V, F, V_suspect=V[:, :2], F_suspect=Fs)


def _umbrella(V: np.ndarray, F: np.ndarray, iterations: int) -> np.ndarray:
    from meshmark.evaluation.attacks import umbrella_smoothing

    return umbrella_smoothing(V, F, iterations)[0]


def test_cropped_and_reordered_copy_is_matched_exactly_with_cut_vertices_missing(cow):
    V, F = cow
    Vc, Fc, kept = _crop(V, F, 0.3, (1, 0, 0))
    perm = np.random.default_rng(0).permutation(len(Vc))
    inv = np.argsort(perm)
    Vp = Vc[perm] + 1e-4  # re-ordered, slightly moved
    V_hat, missing = remesh.match_vertices(V, F, V_suspect=Vp, F_suspect=inv[Fc])
    np.testing.assert_allclose(V_hat[kept], V[kept] + 1e-4, atol=1e-12)
    cut = np.setdiff1d(np.arange(len(V)), kept)
    assert not missing[kept].any() and missing[cut].all()


def test_smoothed_then_cropped_copy_is_matched_by_growing_across_faces(cow):
    V, F = cow
    Vs = _umbrella(V, F, 7)  # moves vertices by up to ~2 mean edges: no positional match
    moved = np.linalg.norm(Vs - V, axis=1) / mean_edge_length(V, F)
    assert (moved > remesh.MATCH_TOLERANCE).mean() > 0.5
    Vc, Fc, kept = _crop(Vs, F, 0.1, (0, 1, 0))
    got = remesh.match_vertices(V, F, V_suspect=Vc, F_suspect=Fc)
    assert got is not None
    V_hat, missing = got
    found = ~missing[kept]
    assert found.mean() >= remesh.MIN_MATCHED
    np.testing.assert_array_equal(V_hat[kept[found]], Vs[kept[found]])


def _flip_one_edge(F: np.ndarray) -> np.ndarray:
    """F with the diagonal of one pair of adjacent triangles flipped (same orientation)."""
    owner = {}
    for i, (a, b, c) in enumerate(F.tolist()):
        for u, v in ((a, b), (b, c), (c, a)):
            owner[u, v] = i
    for i, (a, b, c) in enumerate(F.tolist()):
        j = owner.get((b, a))
        if j is not None and j != i:
            (d,) = set(F[j].tolist()) - {a, b}
            out = F.copy()
            out[i], out[j] = (a, d, c), (b, c, d)
            return out
    raise AssertionError("no interior edge")


def test_simplified_or_retriangulated_copy_is_not_matched(cow):
    V, F = cow
    Vs_simple, Fs_simple = _simplify(V, F, 0.5)
    assert remesh.match_vertices(V, F, V_suspect=Vs_simple, F_suspect=Fs_simple) is None
    Vs = _umbrella(V, F, 7)
    assert remesh.match_vertices(V, F, V_suspect=Vs, F_suspect=F[:-1]) is not None  # control: grows
    assert remesh.match_vertices(V, F, V_suspect=Vs, F_suspect=_flip_one_edge(F[:-1])) is None


def test_match_vertices_multipart_mesh_of_very_different_scales():
    """50 separate parts of radii 1e-3…1: a re-ordered copy, also after noise of 0.1 of
    each vertex's shortest edge, is matched exactly (a global mean-edge tolerance
    confused the small parts' vertices)."""
    from meshmark.alignment.remesh import match_vertices
    from meshmark.evaluation.attacks import reordering
    from meshmark.evaluation.synthetic import multipart_mesh
    from meshmark.mesh import unique_edges

    V, F = multipart_mesh(parts=50, seed=0)
    E = unique_edges(F)
    length = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    shortest = np.full(len(V), np.inf)
    np.minimum.at(shortest, E[:, 0], length)
    np.minimum.at(shortest, E[:, 1], length)
    rng = np.random.default_rng(1)
    for Vs in (V, V + rng.uniform(-1, 1, V.shape) * 0.1 * shortest[:, None]):
        Va, Fa = reordering(Vs, F, None, 2)
        matched = match_vertices(V, F, V_suspect=Va, F_suspect=Fa)
        assert matched is not None
        V_hat, missing = matched
        assert not missing.any()
        np.testing.assert_array_equal(V_hat, Vs)


def test_multipart_mesh_marked_and_reordered_reads_exactly():
    """The mark moves the smallest parts by more than their own edges (its strength is
    relative to the whole diagonal): they are matched by connectivity, so a re-ordered
    copy, also after light noise, reads with correlation 1 (ray casting lost them)."""
    import meshmark
    from meshmark.evaluation.attacks import noise, reordering
    from meshmark.evaluation.synthetic import multipart_mesh

    V, F = multipart_mesh(parts=50, seed=0)
    V_w, key = meshmark.embed(V, F, seed=3)
    for Vs, Fs in (reordering(V_w, F, None, 1), reordering(*noise(V_w, F, 0.05, 2), None, 1)):
        r = meshmark.verify(V, F, Vs, Fs, key)
        assert r.registration["method"] == "icp+matching"
        assert r.present and r.correlation == 1.0
