"""Closest points of a point set on a triangle mesh (for reading a resampled suspect).

A suspect whose connectivity differs from the original's is known exactly only at its
own vertices: its faces between them are flat facets that cut through a curved
original (and, after smoothing, through the mark). ``closest_points`` locates each
suspect vertex on the original surface (face and barycentric coordinates), so that a
field defined on the original's vertices — the band functions, the compensation
regressors — can be evaluated where the suspect was actually sampled
(``meshmark.extraction``, the suspect-vertex channel).

Vectorised: the candidate faces of a point are those incident to its ``k`` nearest
original vertices (``VERTEX_CANDIDATES``); for a suspect registered onto the original
and no farther from it than a few edges, the closest face is among them.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from ..mesh import referenced_mask

# Nearest original vertices whose incident faces are candidates, and the most faces
# per vertex looked at (vertices of higher degree keep their first ones).
VERTEX_CANDIDATES = 4
MAX_FACES_PER_VERTEX = 16
_CHUNK = 1 << 17  # (point, face) pairs per batch


def _closest_on_triangles(P: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray
                          ) -> np.ndarray:
    """Barycentric coordinates (..., 3) of the closest point to P on triangles ABC.

    All inputs (..., 3). Ericson, Real-Time Collision Detection §5.1.5: the Voronoi
    region of the point (a corner, an edge, the interior) decides the formula.
    """
    ab, ac = B - A, C - A
    ap, bp, cp = P - A, P - B, P - C
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        den = va + vb + vc
        v_in, w_in = vb / den, vc / den
    zero, one = np.zeros_like(d1), np.ones_like(d1)
    conds = [(d1 <= 0) & (d2 <= 0), (d3 >= 0) & (d4 <= d3),
             (vc <= 0) & (d1 >= 0) & (d3 <= 0), (d6 >= 0) & (d5 <= d6),
             (vb <= 0) & (d2 >= 0) & (d6 <= 0), (va <= 0) & (d4 >= d3) & (d5 >= d6)]
    v = np.select(conds, [zero, one, t_ab, zero, zero, 1.0 - t_bc], v_in)
    w = np.select(conds, [zero, zero, zero, one, t_ac, t_bc], w_in)
    v, w = np.nan_to_num(v), np.nan_to_num(w)  # degenerate triangles: corner A
    return np.stack([1.0 - v - w, v, w], axis=-1)


def closest_points(V: np.ndarray, F: np.ndarray, X: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest points of X (n, 3) on the mesh (V (m, 3), F (t, 3)).

    Returns (face (n,) int64, bary (n, 3) barycentric coordinates in that face,
    P (n, 3) the closest points). Each point's candidates: the faces incident to its
    ``VERTEX_CANDIDATES`` nearest referenced vertices.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    X = np.asarray(X, dtype=np.float64)
    ids = np.flatnonzero(referenced_mask(F, len(V)))
    # vertex → incident faces, as a padded (m, D) table
    inc = sp.csr_matrix((np.ones(3 * len(F)), (F.ravel(), np.repeat(np.arange(len(F)), 3))),
                        shape=(len(V), len(F)))
    deg = np.diff(inc.indptr)
    D = int(min(MAX_FACES_PER_VERTEX, deg.max()))
    table = np.full((len(V), D), -1, dtype=np.int64)
    for j in range(D):
        has = deg > j
        table[has, j] = inc.indices[inc.indptr[:-1][has] + j]
    k = min(VERTEX_CANDIDATES, len(ids))
    _, near = cKDTree(V[ids]).query(X, k=k)
    near = ids[np.asarray(near).reshape(len(X), k)]
    cand = table[near].reshape(len(X), k * D)
    face = np.zeros(len(X), dtype=np.int64)
    bary = np.zeros((len(X), 3))
    step = max(1, _CHUNK // cand.shape[1])
    for lo in range(0, len(X), step):
        c = cand[lo:lo + step]
        f = np.where(c >= 0, c, 0)
        tri = V[F[f]]  # (b, K, 3 corners, 3)
        P = X[lo:lo + step, None, :]
        bc = _closest_on_triangles(P, tri[..., 0, :], tri[..., 1, :], tri[..., 2, :])
        Q = (bc[..., None] * tri).sum(axis=-2)
        d2 = ((Q - P) ** 2).sum(-1)
        d2[c < 0] = np.inf
        j = np.argmin(d2, axis=1)
        r = np.arange(len(c))
        face[lo:lo + step] = f[r, j]
        bary[lo:lo + step] = bc[r, j]
    P = (bary[:, :, None] * V[F[face]]).sum(axis=1)
    return face, bary, P
