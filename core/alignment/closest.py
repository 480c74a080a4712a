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

    All inputs (..., 3); ``triangle_barycentric`` does Ericson's region test.
    """
    ab, ac, ap = B - A, C - A, P - A
    v, w = triangle_barycentric((ab * ap).sum(-1), (ac * ap).sum(-1), (ab * ab).sum(-1),
                                (ab * ac).sum(-1), (ac * ac).sum(-1))
    return np.stack([1.0 - v - w, v, w], axis=-1)


def triangle_barycentric(
    d1: np.ndarray, d2: np.ndarray, aa: np.ndarray, ab_ac: np.ndarray, cc: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Barycentric (v, w) of the closest point of triangle ABC to P (Ericson, RTCD
    §5.1.5), from d1 = ab·ap, d2 = ac·ap and the triangle's |ab|², ab·ac, |ac|²
    (the other four dot products of Ericson's test follow from these)."""
    d3 = d1 - aa
    d4 = d2 - ab_ac
    d5 = d1 - ab_ac
    d6 = d2 - cc
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        den = va + vb + vc
        v_in, w_in = vb / den, vc / den
    conds = [
        (d1 <= 0) & (d2 <= 0),  # vertex A
        (d3 >= 0) & (d4 <= d3),  # vertex B
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),  # edge AB
        (d6 >= 0) & (d5 <= d6),  # vertex C
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),  # edge AC
        (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0),  # edge BC
    ]
    v = np.select(conds, [0.0, 1.0, t_ab, 0.0, 0.0, 1.0 - t_bc], v_in)
    w = np.select(conds, [0.0, 0.0, 0.0, 1.0, t_ac, t_bc], w_in)
    bad = ~(np.isfinite(v) & np.isfinite(w))  # fully degenerate triangle: take vertex A
    v[bad] = 0.0
    w[bad] = 0.0
    return v, w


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
