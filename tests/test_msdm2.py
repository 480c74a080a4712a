"""Tests of the MSDM2 perceptual metric (meshmark.evaluation.msdm2)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from meshmark.evaluation.msdm2 import closest_points, mean_curvature, msdm2, msdm2_directed

MESHES = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"


def _load(name: str) -> tuple[np.ndarray, np.ndarray]:
    pymeshlab = pytest.importorskip("pymeshlab")
    path = MESHES / name
    if not path.exists():
        pytest.skip(f"{path} not available")
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(path))
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)


@pytest.fixture(scope="module")
def cow():
    return _load("cow.obj")


def _maxdim(V):
    return float(np.ptp(V, axis=0).max())


def _uniform_noise(V, amplitude, seed=0):
    rng = np.random.default_rng(seed)
    return V + rng.uniform(-1, 1, V.shape) * amplitude * _maxdim(V)


def _icosphere(subdiv=4, radius=1.0):
    t = (1 + 5**0.5) / 2
    V = np.array(
        [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
         [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]],
        dtype=float,
    )
    F = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
         [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
         [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    )
    for _ in range(subdiv):
        V, F = _midpoint_subdivide(V, F)
    V = radius * V / np.linalg.norm(V, axis=1, keepdims=True)
    return V, F


def _midpoint_subdivide(V, F):
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    uniq, inv = np.unique(E, axis=0, return_inverse=True)
    mid = len(V) + inv.reshape(3, -1).T  # (t, 3): midpoints of edges 01, 12, 20
    V2 = np.vstack([V, 0.5 * (V[uniq[:, 0]] + V[uniq[:, 1]])])
    a, b, c = F[:, 0], F[:, 1], F[:, 2]
    m01, m12, m20 = mid[:, 0], mid[:, 1], mid[:, 2]
    F2 = np.concatenate(
        [np.c_[a, m01, m20], np.c_[m01, b, m12], np.c_[m20, m12, c], np.c_[m01, m12, m20]]
    )
    return V2, F2


# ----------------------------------------------------------------- building blocks


def test_mean_curvature_of_sphere_is_inverse_radius_once_ball_exceeds_edges():
    V, F = _icosphere(4, radius=2.0)  # edge length ~0.15
    for r in (0.3, 0.45):
        c = mean_curvature(V, F, r)
        assert np.mean(c) == pytest.approx(0.5, rel=0.05)
        assert np.std(c) < 0.01
    # below the edge length it measures dihedral angle per unit radius: exactly 1/r
    np.testing.assert_allclose(
        mean_curvature(V, F, 0.01), 2.0 * mean_curvature(V, F, 0.02), rtol=1e-9
    )


def test_mean_curvature_of_plane_is_zero():
    x = np.linspace(0, 1, 15)
    X, Y = np.meshgrid(x, x)
    V = np.c_[X.ravel(), Y.ravel(), np.zeros(X.size)]
    F = []
    for r in range(14):
        for q in range(14):
            k = r * 15 + q
            F += [[k, k + 1, k + 16], [k, k + 16, k + 15]]
    np.testing.assert_allclose(mean_curvature(V, np.array(F), 0.2), 0.0, atol=1e-12)


def test_closest_points_match_brute_force(cow):
    V, F = cow
    P = _uniform_noise(V, 0.01, seed=3)[::7]
    Q, face, bary = closest_points(P, V, F)
    np.testing.assert_allclose(bary.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(bary >= -1e-12)
    np.testing.assert_allclose(np.einsum("ij,ijk->ik", bary, V[F[face]]), Q, atol=1e-12)
    # brute force over dense barycentric grids of the 60 nearest triangles would be
    # approximate; instead compare against every triangle with the same exact routine
    from meshmark.alignment.closest import triangle_barycentric

    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    AB, AC = B - A, C - A
    for p, q in zip(P[:150], Q[:150], strict=True):
        ap = p - A
        v, w = triangle_barycentric(
            (AB * ap).sum(1), (AC * ap).sum(1), (AB * AB).sum(1), (AB * AC).sum(1),
            (AC * AC).sum(1),
        )
        best = np.min(np.linalg.norm(A + v[:, None] * AB + w[:, None] * AC - p, axis=1))
        assert np.linalg.norm(q - p) <= best + 1e-12


def test_closest_points_of_own_vertices_are_exact(cow):
    V, F = cow
    Q, _, bary = closest_points(V, V, F)
    assert np.array_equal(Q, V)
    assert np.all(bary.max(axis=1) == 1.0)


# ----------------------------------------------------------------- the metric


def test_identical_meshes_give_zero(cow):
    V, F = cow
    assert msdm2(V, F, V.copy(), F) < 1e-12


def test_growing_uniform_noise_gives_strictly_growing_value(cow):
    V, F = cow
    values = [msdm2(V, F, _uniform_noise(V, a, seed=1), F) for a in (1e-4, 5e-4, 2e-3, 5e-3, 2e-2)]
    assert all(0.0 <= v <= 1.0 for v in values)
    assert all(a < b for a, b in zip(values, values[1:], strict=False)), values


def test_value_is_in_unit_interval_even_for_wild_distortion(cow):
    V, F = cow
    rng = np.random.default_rng(2)
    wild = V + rng.normal(size=V.shape) * 0.2 * _maxdim(V)
    value = msdm2(V, F, wild, F)
    assert 0.0 < value <= 1.0


def test_smooth_deformation_scores_lower_than_noise_of_same_rms(cow):
    V, F = cow
    d = _maxdim(V)
    noise = _uniform_noise(V, 3e-3, seed=4) - V
    rms = np.sqrt(np.mean(np.sum(noise**2, axis=1)))
    c = V.mean(axis=0)
    smooth = np.stack(
        [
            np.sin(2 * np.pi * (V[:, 1] - c[1]) / d),
            np.cos(2 * np.pi * (V[:, 2] - c[2]) / d),
            np.sin(2 * np.pi * (V[:, 0] - c[0]) / d),
        ],
        axis=1,
    )
    smooth *= rms / np.sqrt(np.mean(np.sum(smooth**2, axis=1)))
    v_noise = msdm2(V, F, V + noise, F)
    v_smooth = msdm2(V, F, V + smooth, F)
    assert v_smooth < 0.6 * v_noise, (v_smooth, v_noise)


def test_symmetric_version_is_mean_of_both_directions(cow):
    V, F = cow
    W = _uniform_noise(V, 2e-3, seed=5)
    a = msdm2_directed(V, F, W, F)
    b = msdm2_directed(W, F, V, F)
    assert a != b
    assert msdm2(V, F, W, F) == pytest.approx(0.5 * (a + b), rel=1e-12)
    assert msdm2(W, F, V, F) == pytest.approx(msdm2(V, F, W, F), rel=1e-12)


def test_invariant_to_uniform_scale_and_translation(cow):
    V, F = cow
    W = _uniform_noise(V, 2e-3, seed=6)
    base = msdm2(V, F, W, F)
    t = np.array([3.0, -7.0, 11.0])
    assert msdm2(4.0 * V + t, F, 4.0 * W + t, F) == pytest.approx(base, rel=1e-6)


def test_different_connectivity_is_registered_and_noise_still_grows_the_value(cow):
    # At MSDM2's radii (below the cow's edge length) the curvature is resolution
    # dependent, so a remeshed copy does not score 0; but with the connectivity held
    # different, more noise must still mean a larger value.
    V, F = cow
    V2, F2 = _midpoint_subdivide(V, F)  # same surface, 4x the triangles
    values = [msdm2(V, F, _uniform_noise(V2, a, seed=7), F2) for a in (0.0, 2e-3, 1e-2)]
    assert all(0.0 < v <= 1.0 for v in values)
    assert values[0] < values[1] < values[2], values


def test_local_map_highlights_the_distorted_region(cow):
    V, F = cow
    W = V.copy()
    region = V[:, 0] > np.percentile(V[:, 0], 80)
    rng = np.random.default_rng(8)
    W[region] += rng.uniform(-1, 1, (region.sum(), 3)) * 3e-3 * _maxdim(V)
    _, local = msdm2_directed(V, F, W, F, return_local=True)
    far = V[:, 0] < np.percentile(V[:, 0], 50)
    assert local[region].mean() > 5 * local[far].mean()


def test_unreferenced_vertices_are_ignored(cow):
    V, F = cow
    W = _uniform_noise(V, 2e-3, seed=9)
    stray = np.array([[100.0, 100.0, 100.0]])
    base = msdm2(V, F, W, F)
    assert msdm2(np.vstack([V, stray]), F, np.vstack([W, -stray]), F) == pytest.approx(
        base, rel=1e-12
    )
