"""The paper's nonlinear diffusion operator A (§4.1, eqs. 7–9) and the per-vertex /
per-sub-mesh diffusion measure that the adaptive strength uses (end of §4.2).

Conventions as in ``meshmark.evaluation.metrics``: ``V`` (m, 3) float vertices, ``F``
(t, 3) int triangles; unreferenced vertices (degree 0) have no neighbourhood, their
rows are 0 and they are left out of every mean.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .errors import MeshError
from .mesh import adjacency

CAUCHY_C = 2.3849
"""The paper's Cauchy weight constant (95 % asymptotic efficiency on the Gaussian)."""


def as_arrays(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"V must be (m, 3), got {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3:
        raise MeshError(f"F must be (t, 3), got {F.shape}")
    if F.size and (F.min() < 0 or F.max() >= len(V)):
        raise MeshError("F references a vertex index outside V")
    return V, F


def cauchy_weight(x: np.ndarray, c: float = CAUCHY_C) -> np.ndarray:
    """Cauchy weight g(x) = 1 / (1 + x²/c²), elementwise."""
    x = np.asarray(x, dtype=np.float64)
    return 1.0 / (1.0 + (x / c) ** 2)


def diffusion_from_adjacency(V: np.ndarray, Adj: sp.csr_matrix, c: float) -> np.ndarray:
    deg = np.asarray(Adj.sum(axis=1)).ravel()
    ref = deg > 0
    inv_sqrt_d = np.zeros_like(deg)
    inv_sqrt_d[ref] = 1.0 / np.sqrt(deg[ref])
    U = V * inv_sqrt_d[:, None]  # v_i / sqrt(d_i)
    # |grad v_i|^2 = sum_j ||u_i - u_j||^2 = d_i ||u_i||^2 - 2 u_i.(sum_j u_j) + sum_j ||u_j||^2
    # computed edge-wise (not by that expansion) to avoid cancellation.
    Adj_coo = Adj.tocoo()
    i, j = Adj_coo.row, Adj_coo.col
    sq = np.sum((U[i] - U[j]) ** 2, axis=1)
    grad = np.sqrt(np.bincount(i, weights=sq, minlength=len(V)))
    g = cauchy_weight(grad, c)
    # A(v_i) = (1/d_i) sum_j (v_i - v_j)(g_i + g_j)
    w = g[i] + g[j]
    W = sp.csr_matrix((w, (i, j)), shape=Adj.shape)
    wsum = np.asarray(W.sum(axis=1)).ravel()
    A = V * wsum[:, None] - W @ V
    A[ref] /= deg[ref, None]
    A[~ref] = 0.0
    return A


def diffusion_operator(V: np.ndarray, F: np.ndarray, c: float = CAUCHY_C) -> np.ndarray:
    """The paper's nonlinear diffusion operator A (eqs. 7–9) at every vertex.

    ``A(v_i) = (1/d_i) Σ_{j∈N(i)} (v_i − v_j)(g(|∇v_i|) + g(|∇v_j|))`` with
    ``|∇v_i| = sqrt(Σ_{j∈N(i)} ||v_i/√d_i − v_j/√d_j||²)`` and g the Cauchy weight.

    Args:
        V: (m, 3) vertex coordinates.
        F: (t, 3) triangles.
        c: Cauchy constant (model units; default the paper's 2.3849).

    Returns:
        (m, 3) float64; rows of unreferenced vertices are 0.
    """
    V, F = as_arrays(V, F)
    return diffusion_from_adjacency(V, adjacency(F, len(V)), float(c))


def per_vertex_diffusion(V: np.ndarray, F: np.ndarray, c: float = CAUCHY_C) -> np.ndarray:
    """Per-vertex diffusion magnitude |A(v_i)| (m,) float64, 0 at unreferenced vertices.

    High on sharp features and rough areas, low in flat ones: the measure the paper uses
    to lower the strength where the surface is busy (end of §4.2).
    """
    return np.linalg.norm(diffusion_operator(V, F, c), axis=1)


def submesh_diffusion(
    V: np.ndarray, F: np.ndarray, labels: np.ndarray, c: float = CAUCHY_C
) -> np.ndarray:
    """Mean diffusion magnitude |A(v_i)| per sub-mesh.

    A is computed on the whole mesh (a vertex on a sub-mesh border sees all its
    neighbours), then averaged over the referenced vertices of each label.

    Args:
        V: (m, 3) vertices; F: (t, 3) triangles.
        labels: (m,) int partition labels, −1 = no sub-mesh (ignored).
        c: Cauchy constant.

    Returns:
        (P,) float64 with P = labels.max() + 1 (0 if no label ≥ 0); a label with no
        referenced vertex gets 0.
    """
    V, F = as_arrays(V, F)
    labels = np.asarray(labels).astype(np.int64).ravel()
    if labels.shape != (len(V),):
        raise MeshError(f"labels must be ({len(V)},), got {labels.shape}")
    P = int(labels.max()) + 1 if labels.size and labels.max() >= 0 else 0
    if P == 0:
        return np.zeros(0)
    Adj = adjacency(F, len(V))
    ref = np.asarray(Adj.sum(axis=1)).ravel() > 0
    mag = np.linalg.norm(diffusion_from_adjacency(V, Adj, float(c)), axis=1)
    keep = ref & (labels >= 0)
    sums = np.bincount(labels[keep], weights=mag[keep], minlength=P)
    counts = np.bincount(labels[keep], minlength=P)
    out = np.zeros(P)
    nz = counts > 0
    out[nz] = sums[nz] / counts[nz]
    return out
