"""Triangle-mesh basics over plain arrays: validation, edges, adjacency, normals, size.

A mesh is ``V`` (m, 3) float64 vertex positions and ``F`` (t, 3) int64 vertex indices.
Vertices that no face references ("unreferenced") are legal everywhere in meshmark: they
keep their position and take no part in any computation (SPEC §5).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from .defaults import MAX_COORDINATE
from .errors import MeshError


def validate_mesh(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Check and convert a mesh; return ``(V float64 (m,3), F int64 (t,3))``.

    Raises ``MeshError`` with one clear sentence for: wrong shapes, non-finite
    coordinates or coordinates beyond ``defaults.MAX_COORDINATE`` (squared distances and
    the key's fingerprint would overflow), face indices out of range, no usable face,
    a zero-size mesh.
    Faces that repeat a vertex index are kept (they only add self-loops, which the
    edge routines drop).
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F)
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"vertices must be an (m, 3) array, got shape {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3:
        raise MeshError(f"faces must be a (t, 3) array of triangles, got shape {F.shape}")
    if len(V) == 0 or len(F) == 0:
        raise MeshError("the mesh has no vertices or no faces")
    if not np.issubdtype(F.dtype, np.integer):
        if not np.all(np.mod(F, 1) == 0):
            raise MeshError("face indices must be integers")
    F = F.astype(np.int64, copy=False)
    bad = ~np.isfinite(V).all(axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise MeshError(
            f"{int(bad.sum())} vertices have NaN or infinite coordinates (first: vertex {first})"
        )
    if F.min() < 0 or F.max() >= len(V):
        raise MeshError(
            f"face indices must lie in [0, {len(V) - 1}], found {int(F.min())}..{int(F.max())}"
        )
    if float(np.abs(V).max()) > MAX_COORDINATE:
        raise MeshError(f"vertex coordinates reach {float(np.abs(V).max()):.3g}; meshmark "
                        f"handles |coordinates| up to {MAX_COORDINATE:g} (rescale the mesh)")
    proper = (F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])
    if not proper.any():
        raise MeshError("every face repeats a vertex: the mesh has no usable triangle")
    if bbox_diagonal(V, referenced_mask(F, len(V))) <= 0.0:
        raise MeshError("all referenced vertices coincide: the mesh has zero size")
    return V, F


def referenced_mask(F: np.ndarray, m: int) -> np.ndarray:
    """(m,) bool: True for the vertices that at least one face uses."""
    mask = np.zeros(m, dtype=bool)
    mask[np.asarray(F).ravel()] = True
    return mask


def unique_edges(F: np.ndarray) -> np.ndarray:
    """(e, 2) int64 undirected edges of the faces, each once, ``i < j``, self-loops dropped."""
    return _edges_used(F, lambda counts: np.ones(len(counts), dtype=bool))


def boundary_edges(F: np.ndarray) -> np.ndarray:
    """(b, 2) int64 undirected edges used by exactly one face, ``i < j``."""
    return _edges_used(F, lambda counts: counts == 1)


def _edges_used(F: np.ndarray, select: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """The undirected edges of F (``i < j``, no self-loops) whose face count ``select``s."""
    F = np.asarray(F, dtype=np.int64)
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    E.sort(axis=1)
    E = E[E[:, 0] != E[:, 1]]
    if len(E) == 0:
        return E.reshape(0, 2)
    n = int(E.max()) + 1
    codes, counts = np.unique(E[:, 0] * n + E[:, 1], return_counts=True)
    codes = codes[select(counts)]
    return np.stack([codes // n, codes % n], axis=1)


def adjacency(F: np.ndarray, m: int) -> sp.csr_matrix:
    """(m, m) symmetric 0/1 vertex adjacency as CSR (float64)."""
    return edge_matrix(unique_edges(F), m)


def edge_matrix(E: np.ndarray, m: int) -> sp.csr_matrix:
    """(m, m) symmetric CSR with a one at (i, j) and (j, i) for every edge of E (e, 2)."""
    ones = np.ones(len(E))
    A = sp.coo_matrix(
        (np.concatenate([ones, ones]), (np.concatenate([E[:, 0], E[:, 1]]),
                                        np.concatenate([E[:, 1], E[:, 0]]))),
        shape=(m, m),
    )
    return A.tocsr()


def averaging_operator(F: np.ndarray, m: int) -> sp.csr_matrix:
    """(m, m) neighbour-averaging operator P = D⁻¹A; rows of isolated vertices are zero."""
    A = adjacency(F, m)
    deg = np.asarray(A.sum(axis=1)).ravel()
    inv = np.divide(1.0, deg, out=np.zeros_like(deg), where=deg > 0)
    return sp.diags(inv) @ A


def cotangent_smoothing_operator(V: np.ndarray, F: np.ndarray) -> sp.csr_matrix:
    """(m, m) one step of cotangent-weighted Laplacian smoothing, as a matrix Q.

    Q V = (V + W V) / (1 + W 1) row-wise, W_ij = cot α_ij + cot β_ij (the angles opposite
    edge ij): the form of MeshLab's ``apply_coord_laplacian_smoothing`` with cotangent
    weights (the vertex keeps a weight of one, the cotangents are not clipped). As
    there, a vertex on a boundary edge moves along the boundary only: (2 v + Σ its
    boundary neighbours) / (2 + their count). Rows whose total weight is not positive
    (many obtuse angles) keep the vertex where it is.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F)
    m = len(V)
    rows, cols, vals = [], [], []
    for k in range(3):
        i, j, o = F[:, k], F[:, (k + 1) % 3], F[:, (k + 2) % 3]
        a, b = V[i] - V[o], V[j] - V[o]
        cos = (a * b).sum(axis=1)
        sin = np.linalg.norm(np.cross(a, b), axis=1)
        cot = np.divide(cos, sin, out=np.zeros_like(cos), where=sin > 1e-300)
        rows += [i, j]
        cols += [j, i]
        vals += [cot, cot]
    W = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(m, m))
    W = W + sp.identity(m, format="csr")
    border = boundary_edges(F)
    if len(border):
        on = np.zeros(m, dtype=bool)
        on[border.ravel()] = True
        Wb = edge_matrix(border, m) + 2.0 * sp.identity(m, format="csr")
        keep = sp.diags((~on).astype(np.float64))
        W = keep @ W + sp.diags(on.astype(np.float64)) @ Wb
    total = np.asarray(W.sum(axis=1)).ravel()
    good = total > 1e-6
    inv = np.where(good, 1.0 / np.where(good, total, 1.0), 0.0)
    return (sp.diags(inv) @ W + sp.diags((~good).astype(np.float64))).tocsr()


def face_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(t, 3) area-weighted face normals (length = twice the triangle area)."""
    return np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])


def vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(m, 3) unit area-weighted vertex normals; zero rows where undefined.

    Robust to open and non-manifold meshes: each vertex sums the area-weighted normals
    of the faces around it.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    fn = face_normals(V, F)
    N = np.zeros_like(V)
    for c in range(3):
        np.add.at(N, F[:, c], fn)
    norm = np.linalg.norm(N, axis=1, keepdims=True)
    return np.divide(N, norm, out=np.zeros_like(N), where=norm > 0)


def bbox_diagonal(V: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Length of the axis-aligned bounding-box diagonal (same unit as V)."""
    P = np.asarray(V) if mask is None else np.asarray(V)[mask]
    if len(P) == 0:
        return 0.0
    return float(np.linalg.norm(P.max(axis=0) - P.min(axis=0)))


def mean_centroid_distance(V: np.ndarray, mask: np.ndarray | None = None) -> float:
    """d̄ of the standard benchmark: mean distance of the vertices to their centroid."""
    P = np.asarray(V) if mask is None else np.asarray(V)[mask]
    return float(np.linalg.norm(P - P.mean(axis=0), axis=1).mean())


def geometry_summary(V: np.ndarray, F: np.ndarray) -> list[float]:
    """Ten numbers that identify a mesh's geometry up to float32 rounding.

    Centroid (3), bounding-box minimum (3) and maximum (3) and RMS radius of the
    referenced vertices. Compared with a tolerance, it tells a key's original apart
    from another mesh without being fooled by float32/float64 storage differences.
    """
    P = np.asarray(V)[referenced_mask(F, len(V))]
    c = P.mean(axis=0)
    rms = float(np.sqrt(((P - c) ** 2).sum(axis=1).mean()))
    return [float(x) for x in (*c, *P.min(axis=0), *P.max(axis=0), rms)]


def connectivity_digest(F: np.ndarray) -> str:
    """Short sha256 of the undirected edge set (independent of face order and winding)."""
    E = np.ascontiguousarray(unique_edges(F), dtype="<i8")
    return hashlib.sha256(E.tobytes()).hexdigest()[:16]


class MeshInfo:
    """Derived quantities of one mesh (V (m, 3), F (t, 3)), each computed on first use
    and then kept (trimesh's cached properties are the model): verification needs the
    original's edges, normals and referenced vertices in several steps, and computes
    each once through this object. V and F must not change while it is in use.
    """

    def __init__(self, V: np.ndarray, F: np.ndarray) -> None:
        self.V, self.F = V, F

    @cached_property
    def referenced(self) -> np.ndarray:
        """(m,) bool, vertices some face uses."""
        return referenced_mask(self.F, len(self.V))

    @cached_property
    def edges(self) -> np.ndarray:
        """(e, 2) int64 unique undirected edges, i < j."""
        return unique_edges(self.F)

    @cached_property
    def vertex_normals(self) -> np.ndarray:
        """(m, 3) unit area-weighted vertex normals (0 at unreferenced vertices)."""
        return vertex_normals(self.V, self.F)

    @cached_property
    def averaging(self) -> sp.csr_matrix:
        """(m, m) neighbour-averaging operator P = D⁻¹A."""
        return averaging_operator(self.F, len(self.V))

    @cached_property
    def connectivity_digest(self) -> str:
        """``connectivity_digest(F)`` (from the cached edges)."""
        E = np.ascontiguousarray(self.edges, dtype="<i8")
        return hashlib.sha256(E.tobytes()).hexdigest()[:16]

    @cached_property
    def geometry_summary(self) -> list[float]:
        """``geometry_summary(V, F)``."""
        return geometry_summary(self.V, self.F)
