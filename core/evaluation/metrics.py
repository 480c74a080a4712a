"""Visual error metrics of the paper (§4.1): nonlinear diffusion error D and geometric
Laplacian error G. The diffusion operator itself, which the adaptive strength also
uses, lives in ``meshmark.diffusion``.

All functions take ``V`` (m, 3) float vertex coordinates and ``F`` (t, 3) int triangle
indices. ``D`` and ``G`` compare two meshes with the *same* connectivity ``F`` (the
watermark only moves vertices), so ``V`` and ``V_hat`` are both (m, 3) with the same
vertex order. Errors are in squared model units (the first term of ``G`` is in plain
model units, see :func:`laplacian_error`).

Conventions shared by every function here:

* The neighbourhood ``N(i)`` of a vertex is its set of edge neighbours in ``F`` (unique
  undirected edges, both orientations), ``d_i = |N(i)|`` its degree.
* **Unreferenced vertices** (degree 0, e.g. the 1,113 stray vertices of stanford-bunny)
  have no neighbourhood, so ``A`` and ``I`` are undefined there. They are excluded: they
  do not count in ``m`` and add nothing to the sums. If no vertex is referenced the
  errors are 0.
* Everything is vectorised with ``scipy.sparse`` adjacency matrices; the cost is
  O(m + |E|).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..diffusion import CAUCHY_C, diffusion_from_adjacency
from ..diffusion import as_arrays as _as_arrays
from ..errors import MeshError
from ..mesh import adjacency, unique_edges

__all__ = [
    "diffusion_error",
    "geometric_laplacian",
    "laplacian_error",
]


# --------------------------------------------------------------------------- helpers


# --------------------------------------------------------------------------- operators


def geometric_laplacian(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """The geometric Laplacian I of eq. 10 at every vertex.

    ``I(v_i) = v_i − (Σ_j ℓ_ij⁻¹ v_j) / (Σ_j ℓ_ij⁻¹)``, ℓ_ij the length of edge ij in
    this mesh.

    Zero-length edges: ℓ is clamped to ``eps = 1e-12 × bbox diagonal`` (1e-300 if the
    box is degenerate), so a coincident neighbour gets a huge but finite weight and
    dominates the average — the continuous limit ℓ → 0, where I(v_i) → v_i − v_j = 0.
    No division by zero, no NaN.

    Returns:
        (m, 3) float64; rows of unreferenced vertices are 0.
    """
    V, F = _as_arrays(V, F)
    m = len(V)
    E = unique_edges(F)
    out = np.zeros((m, 3))
    if len(E) == 0:
        return out
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    eps = 1e-12 * diag if diag > 0 else 1e-300
    length = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    w = 1.0 / np.maximum(length, eps)
    rows = np.concatenate([E[:, 0], E[:, 1]])
    cols = np.concatenate([E[:, 1], E[:, 0]])
    W = sp.csr_matrix((np.concatenate([w, w]), (rows, cols)), shape=(m, m))
    wsum = np.asarray(W.sum(axis=1)).ravel()
    ref = wsum > 0
    avg = W @ V
    out[ref] = V[ref] - avg[ref] / wsum[ref, None]
    return out


# --------------------------------------------------------------------------- errors


def _check_pair(V: np.ndarray, V_hat: np.ndarray, F: np.ndarray):
    V, F = _as_arrays(V, F)
    V_hat = np.asarray(V_hat, dtype=np.float64)
    if V_hat.shape != V.shape:
        raise MeshError(f"V_hat must have the shape of V {V.shape}, got {V_hat.shape}")
    return V, V_hat, F


def diffusion_error(
    V: np.ndarray, V_hat: np.ndarray, F: np.ndarray, c: float = CAUCHY_C
) -> float:
    """Nonlinear diffusion error D(M, M̂) of the paper (§4.1, eqs. 7–9).

    ``D = (Σ_i ||v_i − v̂_i||² + ||A(v_i) − A(v̂_i)||²) / (2m)``, A the diffusion operator
    (:func:`diffusion_operator`), evaluated on each mesh with its own gradients; both
    meshes share the connectivity F.

    Args:
        V: (m, 3) original vertices.
        V_hat: (m, 3) modified (watermarked) vertices, same order.
        F: (t, 3) triangles shared by both.
        c: Cauchy constant, in model units (default 2.3849).

    Returns:
        D in squared model units. m counts referenced vertices only.

    Notes:
        D is rotation invariant but neither scale invariant (D(sV, sV̂; s·c) = s² D(V, V̂; c))
        nor translation invariant (the gradient of eq. 8 uses v/√d, which a common
        translation changes wherever neighbouring degrees differ) — as printed.
    """
    V, V_hat, F = _check_pair(V, V_hat, F)
    Adj = adjacency(F, len(V))
    ref = np.asarray(Adj.sum(axis=1)).ravel() > 0
    m = int(ref.sum())
    if m == 0:
        return 0.0
    A = diffusion_from_adjacency(V, Adj, float(c))
    A_hat = diffusion_from_adjacency(V_hat, Adj, float(c))
    t1 = np.sum((V[ref] - V_hat[ref]) ** 2)
    t2 = np.sum((A[ref] - A_hat[ref]) ** 2)
    return float((t1 + t2) / (2 * m))


def laplacian_error(V: np.ndarray, V_hat: np.ndarray, F: np.ndarray) -> float:
    """Geometric Laplacian error G(M, M̂) of the paper (§4.1, eq. 10), literally as printed.

    ``G = (Σ_i ||v_i − v̂_i|| + ||I(v_i) − I(v̂_i)||²) / (2m)``, I the geometric Laplacian
    (:func:`geometric_laplacian`), each mesh with its own edge lengths.

    Note: the paper prints the first term *not squared* (a plain distance, unlike D and
    unlike the Karni–Gotsman original [16]); this follows the printed formula, so G mixes
    model units (first term) and squared units (second term). Under a uniform scale s,
    G(sV, sV̂) = s·G₁ + s²·G₂ with G₁, G₂ the two terms at s = 1. G is invariant under
    rigid motions (rotation + translation) applied to both meshes.

    Args:
        V, V_hat: (m, 3) vertices, same order; F: (t, 3) shared triangles.

    Returns:
        G; m counts referenced vertices only (unreferenced ones are left out).
    """
    V, V_hat, F = _check_pair(V, V_hat, F)
    m_all = len(V)
    ref = np.zeros(m_all, dtype=bool)
    ref[np.unique(F)] = True
    m = int(ref.sum())
    if m == 0:
        return 0.0
    I_ = geometric_laplacian(V, F)
    I_hat = geometric_laplacian(V_hat, F)
    t1 = np.sum(np.linalg.norm(V[ref] - V_hat[ref], axis=1))
    t2 = np.sum((I_[ref] - I_hat[ref]) ** 2)
    return float((t1 + t2) / (2 * m))
