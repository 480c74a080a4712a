"""Tests of the paper's visual error metrics D and G (meshmark.evaluation.metrics)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from meshmark.diffusion import (
    CAUCHY_C,
    diffusion_operator,
    per_vertex_diffusion,
    submesh_diffusion,
)
from meshmark.evaluation.metrics import (
    diffusion_error,
    geometric_laplacian,
    laplacian_error,
)

MESHES = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"


# ----------------------------------------------------------------- loop-based oracle


def _neighbours(F, m):
    nb = [set() for _ in range(m)]
    for tri in F:
        for a in range(3):
            i, j = int(tri[a]), int(tri[(a + 1) % 3])
            if i != j:
                nb[i].add(j)
                nb[j].add(i)
    return nb


def _ref_A(V, F, c):
    m = len(V)
    nb = _neighbours(F, m)
    d = [len(n) for n in nb]
    grad = [0.0] * m
    for i in range(m):
        s = 0.0
        for j in nb[i]:
            for k in range(3):
                s += (V[i][k] / math.sqrt(d[i]) - V[j][k] / math.sqrt(d[j])) ** 2
        grad[i] = math.sqrt(s)
    g = [1.0 / (1.0 + (x * x) / (c * c)) for x in grad]
    A = []
    for i in range(m):
        a = [0.0, 0.0, 0.0]
        for j in nb[i]:
            for k in range(3):
                a[k] += (V[i][k] - V[j][k]) * (g[i] + g[j])
        A.append([x / d[i] for x in a] if d[i] else [0.0, 0.0, 0.0])
    return A, d


def _ref_D(V, Vh, F, c=CAUCHY_C):
    A, d = _ref_A(V, F, c)
    Ah, _ = _ref_A(Vh, F, c)
    total, m = 0.0, 0
    for i in range(len(V)):
        if d[i] == 0:
            continue
        m += 1
        total += sum((V[i][k] - Vh[i][k]) ** 2 for k in range(3))
        total += sum((A[i][k] - Ah[i][k]) ** 2 for k in range(3))
    return total / (2 * m)


def _ref_I(V, F):
    nb = _neighbours(F, len(V))
    out = []
    for i in range(len(V)):
        if not nb[i]:
            out.append([0.0, 0.0, 0.0])
            continue
        num, den = [0.0, 0.0, 0.0], 0.0
        for j in nb[i]:
            w = 1.0 / math.dist(V[i], V[j])
            den += w
            for k in range(3):
                num[k] += w * V[j][k]
        out.append([V[i][k] - num[k] / den for k in range(3)])
    return out, nb


def _ref_G(V, Vh, F):
    I_, nb = _ref_I(V, F)
    Ih, _ = _ref_I(Vh, F)
    total, m = 0.0, 0
    for i in range(len(V)):
        if not nb[i]:
            continue
        m += 1
        total += math.dist(V[i], Vh[i])
        total += sum((I_[i][k] - Ih[i][k]) ** 2 for k in range(3))
    return total / (2 * m)


# ----------------------------------------------------------------- fixtures

TET_V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
TET_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])

SQUARE_V = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
SQUARE_F = np.array([[0, 1, 2], [0, 2, 3]])


def _grid(n=12, size=1.0):
    x = np.linspace(0, size, n)
    X, Y = np.meshgrid(x, x)
    V = np.c_[X.ravel(), Y.ravel(), np.zeros(n * n)]
    F = []
    for r in range(n - 1):
        for q in range(n - 1):
            a = r * n + q
            F += [[a, a + 1, a + n + 1], [a, a + n + 1, a + n]]
    return V, np.array(F)


def _bumpy_grid(seed=0):
    V, F = _grid()
    rng = np.random.default_rng(seed)
    V[:, 2] = 0.05 * np.sin(6 * V[:, 0]) * np.cos(5 * V[:, 1]) + 0.01 * rng.standard_normal(len(V))
    return V, F


def _load_cow():
    pymeshlab = pytest.importorskip("pymeshlab")
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(MESHES / "cow.obj"))
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)


# ----------------------------------------------------------------- hand-computed cases


def test_square_one_vertex_moved_matches_hand_computation():
    # 2-triangle unit square, vertex 2 lifted by h along z.  Edges: 01 12 23 30 02.
    # Degrees d = (3, 2, 3, 2).  G by hand: only vertex 2 moves, so the first term is h;
    # I(v_i) for the flat square are in-plane, so the second term can be computed exactly.
    h = 0.1
    Vh = SQUARE_V.copy()
    Vh[2, 2] = h
    # geometric Laplacian of vertex 1 (neighbours 0 at dist 1, 2 at dist 1 / sqrt(1+h^2)):
    l12 = math.sqrt(1 + h * h)
    w0, w2 = 1.0, 1.0 / l12
    I1_hat_z = 0.0 - (w2 * h) / (w0 + w2)
    I1_z = 0.0
    assert geometric_laplacian(Vh, SQUARE_F)[1, 2] == pytest.approx(I1_hat_z, rel=1e-12)
    assert geometric_laplacian(SQUARE_V, SQUARE_F)[1, 2] == pytest.approx(I1_z, abs=1e-15)
    assert laplacian_error(SQUARE_V, Vh, SQUARE_F) == pytest.approx(
        _ref_G(SQUARE_V.tolist(), Vh.tolist(), SQUARE_F.tolist()), rel=1e-12
    )
    assert diffusion_error(SQUARE_V, Vh, SQUARE_F) == pytest.approx(
        _ref_D(SQUARE_V.tolist(), Vh.tolist(), SQUARE_F.tolist()), rel=1e-12
    )


def test_tetrahedron_diffusion_operator_closed_form():
    # On a tetrahedron every vertex has degree 3, so u = v / sqrt(3) and
    # |grad v_i|^2 = (1/3) sum_j ||v_i - v_j||^2.
    A = diffusion_operator(TET_V, TET_F)
    g0 = 1.0 / (1.0 + (3.0 / 3.0) / CAUCHY_C**2)  # vertex 0: three edges of length 1
    g1 = 1.0 / (1.0 + (1.0 + 2.0 + 2.0) / 3.0 / CAUCHY_C**2)  # 1 edge of 1, 2 of sqrt 2
    # A(v_0) = (1/3) * sum_j (v0 - vj)(g0 + gj); by symmetry g1 = g2 = g3
    expected = (1 / 3) * (g0 + g1) * (3 * TET_V[0] - TET_V[1:].sum(axis=0))
    np.testing.assert_allclose(A[0], expected, rtol=1e-12)


def test_tetrahedron_errors_match_loop_reference():
    rng = np.random.default_rng(1)
    Vh = TET_V + 0.05 * rng.standard_normal(TET_V.shape)
    assert diffusion_error(TET_V, Vh, TET_F) == pytest.approx(
        _ref_D(TET_V.tolist(), Vh.tolist(), TET_F.tolist()), rel=1e-12
    )
    assert laplacian_error(TET_V, Vh, TET_F) == pytest.approx(
        _ref_G(TET_V.tolist(), Vh.tolist(), TET_F.tolist()), rel=1e-12
    )


def test_bumpy_grid_errors_match_loop_reference_for_several_c():
    V, F = _bumpy_grid()
    Vh = V + 0.01 * np.random.default_rng(2).standard_normal(V.shape)
    for c in (0.1, 1.0, CAUCHY_C):
        assert diffusion_error(V, Vh, F, c=c) == pytest.approx(
            _ref_D(V.tolist(), Vh.tolist(), F.tolist(), c), rel=1e-10
        )
    assert laplacian_error(V, Vh, F) == pytest.approx(
        _ref_G(V.tolist(), Vh.tolist(), F.tolist()), rel=1e-10
    )


# ----------------------------------------------------------------- properties


def test_identical_meshes_give_zero_error():
    V, F = _bumpy_grid()
    assert diffusion_error(V, V.copy(), F) == 0.0
    assert laplacian_error(V, V.copy(), F) == 0.0


def test_larger_displacement_gives_larger_error():
    V, F = _bumpy_grid()
    pattern = np.random.default_rng(3).standard_normal(V.shape)
    D = [diffusion_error(V, V + s * pattern, F) for s in (1e-4, 1e-3, 1e-2, 1e-1)]
    G = [laplacian_error(V, V + s * pattern, F) for s in (1e-4, 1e-3, 1e-2, 1e-1)]
    assert all(a < b for a, b in zip(D, D[1:], strict=False))
    assert all(a < b for a, b in zip(G, G[1:], strict=False))


def test_diffusion_error_scales_quadratically_with_scaled_cauchy_constant():
    V, F = _bumpy_grid()
    Vh = V + 0.01 * np.random.default_rng(4).standard_normal(V.shape)
    base = diffusion_error(V, Vh, F, c=CAUCHY_C)
    for s in (0.5, 3.0, 10.0):
        assert diffusion_error(s * V, s * Vh, F, c=s * CAUCHY_C) == pytest.approx(
            s * s * base, rel=1e-10
        )
    # with c fixed, D is not scale invariant: the ratio to s^2 changes
    s = 10.0
    assert diffusion_error(s * V, s * Vh, F) != pytest.approx(s * s * base, rel=1e-3)


def test_laplacian_error_scales_as_linear_plus_quadratic_term():
    # G(s) = s*G1 + s^2*G2  =>  G(4) - 4 G(1) = 6 (G(2) - 2 G(1))
    V, F = _bumpy_grid()
    Vh = V + 0.01 * np.random.default_rng(5).standard_normal(V.shape)
    g1, g2, g4 = (laplacian_error(s * V, s * Vh, F) for s in (1.0, 2.0, 4.0))
    assert g2 - 2 * g1 > 0  # the squared smoothness term is present
    assert g4 - 4 * g1 == pytest.approx(6 * (g2 - 2 * g1), rel=1e-9)


def test_rigid_motion_invariance():
    V, F = _bumpy_grid()
    Vh = V + 0.01 * np.random.default_rng(6).standard_normal(V.shape)
    Q, _ = np.linalg.qr(np.random.default_rng(7).standard_normal((3, 3)))
    t = np.array([0.3, -1.2, 2.0])
    # D: rotation invariant
    assert diffusion_error(V @ Q.T, Vh @ Q.T, F) == pytest.approx(diffusion_error(V, Vh, F))
    # G: rotation and translation invariant
    assert laplacian_error(V @ Q.T + t, Vh @ Q.T + t, F) == pytest.approx(
        laplacian_error(V, Vh, F), rel=1e-9
    )
    # D is not translation invariant on a mesh with mixed degrees (eq. 8 uses v/sqrt(d))
    assert diffusion_error(V + 5 * t, Vh + 5 * t, F) != pytest.approx(
        diffusion_error(V, Vh, F), rel=1e-6
    )


def test_unreferenced_vertices_are_excluded():
    V, F = _bumpy_grid()
    Vh = V + 0.01 * np.random.default_rng(8).standard_normal(V.shape)
    extra = np.array([[9.0, 9, 9], [-9.0, 3, 1]])
    V2 = np.vstack([V, extra])
    Vh2 = np.vstack([Vh, extra + 1.0])  # even a moved stray vertex does not count
    assert diffusion_error(V2, Vh2, F) == pytest.approx(diffusion_error(V, Vh, F), rel=1e-13)
    assert laplacian_error(V2, Vh2, F) == pytest.approx(laplacian_error(V, Vh, F), rel=1e-13)
    assert np.all(per_vertex_diffusion(V2, F)[-2:] == 0.0)


def test_zero_length_edge_gives_finite_values():
    V = SQUARE_V.copy()
    V[2] = V[1]  # edge 1-2 collapses
    Vh = V.copy()
    Vh[3, 2] = 0.1
    I_ = geometric_laplacian(V, SQUARE_F)
    assert np.all(np.isfinite(I_))
    np.testing.assert_allclose(I_[1], 0.0, atol=1e-9)  # the coincident neighbour dominates
    assert np.isfinite(laplacian_error(V, Vh, SQUARE_F))
    assert np.isfinite(diffusion_error(V, Vh, SQUARE_F))


def test_submesh_diffusion_is_mean_magnitude_per_label():
    V, F = _bumpy_grid()
    labels = (V[:, 0] > 0.5).astype(np.int64)
    labels[:5] = -1
    mag = per_vertex_diffusion(V, F)
    out = submesh_diffusion(V, F, labels)
    assert out.shape == (2,)
    for p in range(2):
        assert out[p] == pytest.approx(mag[labels == p].mean(), rel=1e-12)


def test_submesh_diffusion_is_higher_on_rough_part():
    V, F = _grid(16)
    rough = V[:, 0] > 0.5
    V[rough, 2] = 0.02 * np.random.default_rng(9).standard_normal(rough.sum())
    labels = rough.astype(np.int64)
    border = (V[:, 0] == 0) | (V[:, 0] == 1) | (V[:, 1] == 0) | (V[:, 1] == 1)
    labels[border] = -1  # a flat mesh border has a nonzero in-plane A; leave it out
    out = submesh_diffusion(V, F, labels)
    assert out[1] > 5 * out[0]


def test_submesh_diffusion_empty_label_is_zero():
    V, F = _bumpy_grid()
    labels = np.zeros(len(V), dtype=np.int64)
    labels[0] = 2  # label 1 has no vertex
    out = submesh_diffusion(V, F, labels)
    assert out.shape == (3,) and out[1] == 0.0 and out[0] > 0


def test_cow_metrics_are_fast_and_positive():
    V, F = _load_cow()
    Vh = V + 1e-3 * np.random.default_rng(10).standard_normal(V.shape)
    assert diffusion_error(V, Vh, F) > 0
    assert laplacian_error(V, Vh, F) > 0
    assert diffusion_error(V, Vh, F) == pytest.approx(
        _ref_D(V.tolist(), Vh.tolist(), F.tolist()), rel=1e-9
    )
