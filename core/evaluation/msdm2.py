"""MSDM2 perceptual distance between two triangle meshes.

G. Lavoué, "A Multiscale Metric for 3D Mesh Visual Quality Assessment", Computer
Graphics Forum (Proc. SGP) 30(5), 2011. The constants below follow the author's own
reference implementation (MEPP, ``src/components/Distance/MSDM2/src/MSDM2_Component.cpp``
and ``mepp_component_MSDM2_plugin.cpp``, G. Lavoué 2011):

* ``maxdim`` = largest side of the axis-aligned bounding box of the mesh being
  projected onto (the reference of each direction); all radii are fractions of it and
  curvatures are multiplied by it (so they are dimensionless).
* 3 scales i = 0, 1, 2: curvature radius r_i = (0.002 + 0.001·i)·maxdim and
  neighbourhood radius h_i = 5·r_i, i.e. h ∈ {0.010, 0.015, 0.020}·maxdim.
* Curvature = (|κ_max| + |κ_min|)/2 from the Cohen-Steiner–Morvan normal-cycle tensor.
* Gaussian weights of standard deviation h/2 over the neighbourhood.
* Local statistics over each neighbourhood, with the constant K = 1 in every
  denominator:
  ``L = |μ_X − μ_Y| / (max(μ_X, μ_Y) + 1)``,
  ``C = |σ_X − σ_Y| / (max(σ_X, σ_Y) + 1)``,
  ``S = |σ_X σ_Y − σ_XY| / (σ_X σ_Y + 1)``,
  combined as ``(α L + β C + γ S)/(α + β + γ)`` with α = β = 1, γ = 0.5 (exponent 1),
  averaged over the scales.
* Minkowski pooling over the vertices of the distorted mesh, exponent 3:
  ``MSDM2(X→Y) = (mean_v LMSDM2(v)^3)^(1/3)``.
* Symmetric MSDM2 = mean of the two directions (the MEPP default, "Symmetric").

Registration (as in the paper): every vertex of the mesh X being scored is projected on
the closest point of the surface of the other mesh Y, and Y's curvature is interpolated
there (barycentric coordinates), so X and Y may have different connectivity.

Simplifications, all vectorised (documented deviations from MEPP):

* Curvature: the normal-cycle tensor over a Euclidean ball,
  ``T(v) = (1/(π r²)) Σ_e β(e) |e ∩ B(v, r)| ê êᵀ`` over the edges incident to a
  vertex inside the ball (β the signed dihedral angle; boundary and non-manifold edges
  carry none), as MEPP does over a geodesic ball; the curvature is
  (|λ1| + |λ2|)/2 of its two largest absolute eigenvalues. Like MEPP's, this estimate
  equals the true mean curvature only when r exceeds the edge length; below that it
  measures dihedral angle per unit radius (MSDM2's radii are usually of that order).
* Neighbourhoods: the vertices of X in the Euclidean ball of radius h (cKDTree), not a
  geodesic ball with the sphere/edge intersection points.
* Interpolation at the projection uses the true barycentric coordinates of the closest
  point (MEPP uses Heron areas built from the distances to the unprojected vertex).
* The covariance is normalised by the sum of its own weights (MEPP divides by the other
  weight sum); with this choice |σ_XY| ≤ σ_X σ_Y.
* Closest points: exact point–triangle distance over candidate triangles (8 nearest
  triangle centroids plus up to 8 triangles around the nearest vertex).
* The result is clipped to [0, 1] (S can in principle reach 2, so LMSDM2 ≤ 1.2).

Unreferenced vertices are ignored on both sides.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..alignment.closest import triangle_barycentric
from ..errors import MeshError, ParameterError

__all__ = ["msdm2", "msdm2_directed", "mean_curvature", "closest_points"]

N_SCALES = 3
CURV_RADIUS_0 = 0.002
CURV_RADIUS_STEP = 0.001
NEIGHBOURHOOD_FACTOR = 5.0
K_CONST = 1.0
ALPHA, BETA, GAMMA = 1.0, 1.0, 0.5
POOLING_EXPONENT = 3.0
_N_CANDIDATES = 8
_MAX_INCIDENT = 8


# --------------------------------------------------------------------------- geometry


def _max_dim(V: np.ndarray) -> float:
    return float(np.max(V.max(axis=0) - V.min(axis=0)))


def _face_normals_areas(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    cr = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    nrm = np.linalg.norm(cr, axis=1)
    N = np.zeros_like(cr)
    ok = nrm > 0
    N[ok] = cr[ok] / nrm[ok, None]
    return N, 0.5 * nrm


def _curved_edges(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interior manifold edges with a nonzero dihedral angle.

    Returns (E (e, 2) int64 endpoints, β (e,) signed dihedral angle in radians).
    Boundary and non-manifold edges (β undefined) and zero-length edges are left out.
    """
    m = len(V)
    N, _ = _face_normals_areas(V, F)
    a = F.ravel()  # half-edges a -> b of face f
    b = F[:, [1, 2, 0]].ravel()
    f = np.repeat(np.arange(len(F)), 3)
    key = np.minimum(a, b) * m + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    start = np.r_[0, np.flatnonzero(np.diff(ks)) + 1]
    count = np.diff(np.r_[start, len(ks)])
    two = start[count == 2]
    h1, h2 = order[two], order[two + 1]
    opposite = (a[h1] == b[h2]) & (b[h1] == a[h2])
    h1, h2 = h1[opposite], h2[opposite]
    e = V[b[h1]] - V[a[h1]]
    L = np.linalg.norm(e, axis=1)
    ok = L > 0
    h1, h2, e, L = h1[ok], h2[ok], e[ok], L[ok]
    n1, n2 = N[f[h1]], N[f[h2]]
    sine = np.einsum("ij,ij->i", np.cross(n1, n2), e) / L
    cosine = np.einsum("ij,ij->i", n1, n2)
    beta = np.arctan2(sine, cosine)
    keep = beta != 0
    return np.c_[a[h1], b[h1]][keep], beta[keep]


def _pair_sum(i: np.ndarray, j: np.ndarray, vals: np.ndarray, n: int, sign: float = 1.0):
    """Σ over the symmetric pair list {(i, j), (j, i)} given the i < j half: each pair
    adds ``vals`` to i and ``sign·vals`` to j."""
    return np.bincount(i, weights=vals, minlength=n) + sign * np.bincount(
        j, weights=vals, minlength=n
    )


class _Prepared:
    """Per-mesh data reused across scales and directions: referenced vertices, curved
    edges with their tensors, vertex→edge incidence, and a k-d tree."""

    def __init__(self, V: np.ndarray, F: np.ndarray):
        self.V = np.asarray(V, dtype=np.float64)
        self.F = np.asarray(F, dtype=np.int64)
        m = len(self.V)
        self.used = np.unique(self.F)
        self.X = self.V[self.used]
        self.cols = [np.ascontiguousarray(self.X[:, k]) for k in range(3)]
        self.tree = cKDTree(self.X)
        E, beta = _curved_edges(self.V, self.F)
        self.E, self.beta = E, beta
        d = self.V[E[:, 1]] - self.V[E[:, 0]]
        u = d / np.linalg.norm(d, axis=1, keepdims=True)
        # β · ê êᵀ as the 6 independent components xx yy zz xy xz yz
        self.tensor = beta[:, None] * np.stack(
            [u[:, 0] ** 2, u[:, 1] ** 2, u[:, 2] ** 2, u[:, 0] * u[:, 1],
             u[:, 0] * u[:, 2], u[:, 1] * u[:, 2]], axis=1
        )
        # vertex -> incident curved edges (CSR over full vertex ids)
        ends = np.concatenate([E[:, 0], E[:, 1]])
        eid = np.concatenate([np.arange(len(E)), np.arange(len(E))])
        order = np.argsort(ends, kind="stable")
        self.inc_edges = eid[order]
        self.inc_ptr = np.r_[0, np.cumsum(np.bincount(ends, minlength=m))]

    def pairs(self, r: float) -> tuple[np.ndarray, np.ndarray]:
        """Unordered pairs i < j (indices into ``used``) with |x_i − x_j| ≤ r."""
        P = self.tree.query_pairs(r, output_type="ndarray")
        return P[:, 0], P[:, 1]

    def curvature(self, radius: float, scale: float) -> np.ndarray:
        """Unsigned mean curvature (|κ1| + |κ2|)/2 at the referenced vertices, ×scale.

        Normal-cycle tensor over the ball B(v, radius):
        T(v) = (1/(π r²)) Σ_e β_e |e ∩ B| ê êᵀ over the curved edges incident to a
        vertex inside the ball (MEPP's neighbourhood; Euclidean instead of geodesic).
        """
        n = len(self.used)
        out = np.zeros(n)
        if len(self.E) == 0:
            return out
        i, j = self.pairs(radius)
        idx = np.arange(n)
        centre = np.concatenate([idx, i, j])  # ordered pairs (centre, inside vertex)
        inside = self.used[np.concatenate([idx, j, i])]
        cnt = self.inc_ptr[inside + 1] - self.inc_ptr[inside]
        rows = np.repeat(centre, cnt)
        first = np.repeat(self.inc_ptr[inside] - np.cumsum(cnt) + cnt, cnt)
        e = self.inc_edges[first + np.arange(cnt.sum())]
        via = np.repeat(inside, cnt)
        Vc = self.X[rows]
        p0 = self.V[self.E[e, 0]]
        p1 = self.V[self.E[e, 1]]
        other = np.where(self.E[e, 0] == via, self.E[e, 1], self.E[e, 0])
        r2 = radius * radius
        # an edge with both ends inside is reached from both: count it half each time
        both = np.sum((self.V[other] - Vc) ** 2, axis=1) <= r2
        w = np.where(both, 0.5, 1.0)
        # |e ∩ B|: segment p0 + t d, t in [0, 1], against the sphere (Vc, r)
        dvec = p1 - p0
        f0 = p0 - Vc
        qa = np.sum(dvec * dvec, axis=1)
        qb = np.sum(dvec * f0, axis=1)
        qc = np.sum(f0 * f0, axis=1) - r2
        disc = np.maximum(qb * qb - qa * qc, 0.0)
        sq = np.sqrt(disc)
        t1 = np.clip((-qb - sq) / qa, 0.0, 1.0)
        t2 = np.clip((-qb + sq) / qa, 0.0, 1.0)
        length = np.sqrt(qa) * (t2 - t1)
        coef = w * length
        T6 = np.stack(
            [np.bincount(rows, weights=coef * self.tensor[e, k], minlength=n) for k in range(6)],
            axis=1,
        ) / (np.pi * r2)
        T = np.empty((n, 3, 3))
        T[:, 0, 0], T[:, 1, 1], T[:, 2, 2] = T6[:, 0], T6[:, 1], T6[:, 2]
        T[:, 0, 1] = T[:, 1, 0] = T6[:, 3]
        T[:, 0, 2] = T[:, 2, 0] = T6[:, 4]
        T[:, 1, 2] = T[:, 2, 1] = T6[:, 5]
        lam = np.abs(np.linalg.eigvalsh(T))
        lam.sort(axis=1)
        return 0.5 * (lam[:, 2] + lam[:, 1]) * scale


def mean_curvature(
    V: np.ndarray, F: np.ndarray, radius: float, scale: float = 1.0
) -> np.ndarray:
    """Unsigned mean curvature (|κ1| + |κ2|)/2 per vertex at a given radius.

    Normal-cycle (Cohen-Steiner–Morvan) tensor over the Euclidean ball of ``radius``
    (model units) around each vertex, normalised by the disc area π r² (see the module
    docstring); converges to the true value once the radius exceeds the edge length.

    Args:
        V: (m, 3) vertices; F: (t, 3) triangles.
        radius: ball radius, model units.
        scale: multiplier of the result (MSDM2 uses maxdim, making it dimensionless).

    Returns:
        (m,) float64, 1/model units × scale; 0 at unreferenced vertices.
    """
    prep = _Prepared(V, F)
    out = np.zeros(len(prep.V))
    if len(prep.used):
        out[prep.used] = prep.curvature(radius, scale)
    return out


def closest_points(
    P: np.ndarray, V: np.ndarray, F: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest point on the surface (V, F) to each query point.

    Candidates per point: the 8 triangles with the nearest centroids plus up to 8
    triangles around the nearest vertex; the exact point–triangle distance picks one.

    Args:
        P: (n, 3) query points; V: (m, 3); F: (t, 3).

    Returns:
        (Q (n, 3) closest points, face (n,) int64 triangle index, bary (n, 3)).
    """
    P = np.asarray(P, dtype=np.float64)
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    n, t = len(P), len(F)
    k = min(_N_CANDIDATES, t)
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    AB, AC = B - A, C - A
    # dot products accumulated coordinate by coordinate, in the same order as d1, d2
    # below, so that a query point equal to a corner gets exactly that corner
    aa, ab_ac, cc = np.zeros(t), np.zeros(t), np.zeros(t)
    for c in range(3):
        aa += AB[:, c] * AB[:, c]
        ab_ac += AB[:, c] * AC[:, c]
        cc += AC[:, c] * AC[:, c]
    _, cand = cKDTree((A + B + C) / 3.0).query(P, k=k)
    cand = np.asarray(cand).reshape(n, k)
    # triangles around the nearest referenced vertex (padded incidence table)
    used = np.unique(F)
    _, near = cKDTree(V[used]).query(P)
    near = used[near]
    fv = F.ravel()
    order = np.argsort(fv, kind="stable")
    fv_sorted = fv[order]
    starts = np.searchsorted(fv_sorted, near)
    inc = np.empty((n, _MAX_INCIDENT), dtype=np.int64)
    for s in range(_MAX_INCIDENT):
        pos = np.minimum(starts + s, len(fv) - 1)
        hit = fv_sorted[pos] == near
        inc[:, s] = np.where(hit, order[pos] // 3, order[starts] // 3)
    cand = np.concatenate([cand, inc], axis=1)
    nc = cand.shape[1]
    flat = cand.ravel()
    rows = np.repeat(np.arange(n), nc)
    d1 = np.zeros(len(flat))
    d2 = np.zeros(len(flat))
    pp = np.zeros(len(flat))
    for c in range(3):
        ap = P[rows, c] - A[flat, c]
        d1 += AB[flat, c] * ap
        d2 += AC[flat, c] * ap
        pp += ap * ap
    v, w = triangle_barycentric(d1, d2, aa[flat], ab_ac[flat], cc[flat])
    # |Q − P|² with Q − P = v·ab + w·ac − ap, expanded into the dot products above
    dist2 = pp - 2 * (v * d1 + w * d2) + v * v * aa[flat] + 2 * v * w * ab_ac[flat]
    dist2 += w * w * cc[flat]
    best = np.argmin(dist2.reshape(n, nc), axis=1)
    sel = np.arange(n) * nc + best
    face = flat[sel]
    vs, ws = v[sel], w[sel]
    bary = np.stack([1.0 - vs - ws, vs, ws], axis=1)
    Q = bary[:, :1] * A[face] + bary[:, 1:2] * B[face] + bary[:, 2:] * C[face]
    return Q, face, bary


# --------------------------------------------------------------------------- metric


def _local_scores(
    prep: _Prepared, cX: np.ndarray, M: np.ndarray, cM: np.ndarray, h: float
) -> np.ndarray:
    """LMSDM2 at one scale for every referenced vertex of X, given its matches M on Y.

    Single pass over the i < j half of the ball pairs; the moments are taken of the
    differences to the centre vertex's value (shift invariant, better conditioned).
    """
    n = len(cX)
    i, j = prep.pairs(h)
    k = -1.0 / (2.0 * (h / 2.0) ** 2)
    x = prep.cols
    dX2 = (x[0][j] - x[0][i]) ** 2 + (x[1][j] - x[1][i]) ** 2 + (x[2][j] - x[2][i]) ** 2
    dM2 = np.sum((M[j] - M[i]) ** 2, axis=1)
    w1 = np.exp(k * dX2)
    w2 = np.exp(k * dM2)
    a = cX[j] - cX[i]  # value at the far end minus value at the centre; −a seen from j
    b = cM[j] - cM[i]
    W1 = 1.0 + _pair_sum(i, j, w1, n)
    W2 = 1.0 + _pair_sum(i, j, w2, n)
    m1 = _pair_sum(i, j, w1 * a, n, -1.0) / W1
    m2 = _pair_sum(i, j, w2 * b, n, -1.0) / W2
    n1 = _pair_sum(i, j, w2 * a, n, -1.0) / W2
    var1 = _pair_sum(i, j, w1 * a * a, n) / W1 - m1 * m1
    var2 = _pair_sum(i, j, w2 * b * b, n) / W2 - m2 * m2
    cov = _pair_sum(i, j, w2 * a * b, n) / W2 - m2 * n1
    mu1 = cX + m1
    mu2 = cM + m2
    s1 = np.sqrt(np.maximum(var1, 0.0))
    s2 = np.sqrt(np.maximum(var2, 0.0))
    L = np.abs(mu1 - mu2) / (np.maximum(mu1, mu2) + K_CONST)
    C = np.abs(s1 - s2) / (np.maximum(s1, s2) + K_CONST)
    S = np.abs(s1 * s2 - cov) / (s1 * s2 + K_CONST)
    return (ALPHA * L + BETA * C + GAMMA * S) / (ALPHA + BETA + GAMMA)


def _directed(
    X: _Prepared, Y: _Prepared, n_scales: int
) -> tuple[float, np.ndarray]:
    """MSDM2(X → Y): X's referenced vertices scored against Y (the reference)."""
    if len(X.used) == 0 or len(Y.used) == 0:
        raise MeshError("both meshes need at least one triangle")
    maxdim = _max_dim(Y.X)
    if maxdim <= 0:
        raise MeshError("the reference mesh has a degenerate bounding box")
    Q, face, bary = closest_points(X.X, Y.V, Y.F)
    cY_full = np.zeros(len(Y.V))
    local = np.zeros(len(X.used))
    for s in range(n_scales):
        r = (CURV_RADIUS_0 + CURV_RADIUS_STEP * s) * maxdim
        cX = X.curvature(r, maxdim)
        cY_full[Y.used] = Y.curvature(r, maxdim)
        cM = np.einsum("ij,ij->i", bary, cY_full[Y.F[face]])
        local += _local_scores(X, cX, Q, cM, NEIGHBOURHOOD_FACTOR * r)
    local /= n_scales
    value = float(np.mean(local**POOLING_EXPONENT) ** (1.0 / POOLING_EXPONENT))
    return min(max(value, 0.0), 1.0), local


def msdm2_directed(
    V_ref: np.ndarray,
    F_ref: np.ndarray,
    V_dist: np.ndarray,
    F_dist: np.ndarray,
    *,
    n_scales: int = N_SCALES,
    return_local: bool = False,
) -> float | tuple[float, np.ndarray]:
    """One-directional MSDM2: the vertices of the distorted mesh are scored against the
    reference (projected on its surface). See the module docstring for the constants.

    Args:
        V_ref, F_ref: reference mesh (m1, 3), (t1, 3).
        V_dist, F_dist: distorted mesh (m2, 3), (t2, 3); any connectivity.
        n_scales: number of scales (MEPP allows 1–3; default 3).
        return_local: also return the per-vertex LMSDM2 (m2,) (0 at unreferenced ones).

    Returns:
        MSDM2 in [0, 1] (0 = identical), optionally with the local map.
    """
    if n_scales < 1:
        raise ParameterError("n_scales must be >= 1")
    X = _Prepared(V_dist, F_dist)
    value, local = _directed(X, _Prepared(V_ref, F_ref), n_scales)
    if return_local:
        full = np.zeros(len(X.V))
        full[X.used] = local
        return value, full
    return value


def msdm2(
    V_ref: np.ndarray,
    F_ref: np.ndarray,
    V_dist: np.ndarray,
    F_dist: np.ndarray,
    *,
    n_scales: int = N_SCALES,
) -> float:
    """Symmetric MSDM2 (Lavoué 2011): mean of both directions, in [0, 1].

    0 means identical; values near 1 mean severe visible distortion. Scale invariant
    (radii and curvatures are relative to the bounding box) and invariant to a common
    rigid motion of both meshes. The meshes may have different connectivity.

    Args:
        V_ref: (m1, 3) reference vertices; F_ref: (t1, 3) triangles.
        V_dist: (m2, 3) distorted vertices; F_dist: (t2, 3) triangles.
        n_scales: number of scales (default 3, as in the paper).
    """
    if n_scales < 1:
        raise ParameterError("n_scales must be >= 1")
    R = _Prepared(V_ref, F_ref)
    D = _Prepared(V_dist, F_dist)
    a, _ = _directed(D, R, n_scales)
    b, _ = _directed(R, D, n_scales)
    return 0.5 * (a + b)
