"""Vertex partitioning into sub-meshes of about ``patch_size`` vertices with METIS.

pymetis is imported lazily: verification never re-partitions (the labels are in the
key), and pymetis has no Windows wheels, so a Blender user on Windows can still verify.
Embedding without pymetis falls back to recursive inertial bisection (a geometric
partitioner, deterministic, in numpy), and says so in the key.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .errors import ParameterError
from .mesh import adjacency, referenced_mask


def patch_count(n_referenced: int, patch_size: int) -> int:
    """P = max(1, round(m / patch_size)) of SPEC §2 (m = referenced vertices)."""
    return max(1, int(round(n_referenced / float(patch_size))))


def metis_available() -> bool:
    """True when pymetis can be imported (not on Windows, where it has no wheels)."""
    try:
        import pymetis  # noqa: F401
    except ImportError:
        return False
    return True


def partition_vertices(F: np.ndarray, m: int, patch_size: int = 500, seed: int = 0,
                       V_for_fallback: np.ndarray | None = None) -> np.ndarray:
    """Partition the vertex graph; return labels (m,) int32 in 0..P-1, -1 for unreferenced.

    METIS (k-way, seeded) runs on the graph of referenced vertices only, so unreferenced
    vertices never enter a sub-mesh. Labels are renumbered to be contiguous: METIS may
    leave a part empty on tiny or disconnected graphs. The labels go into the key, so
    extraction never re-partitions (METIS output may differ between versions).
    Without pymetis, ``V_for_fallback`` (m, 3) positions feed the geometric fallback.
    """
    if patch_size < 8:
        raise ParameterError(f"patch size must be at least 8 vertices, got {patch_size}")
    used = referenced_mask(F, m)
    idx = np.flatnonzero(used)
    labels = np.full(m, -1, dtype=np.int32)
    P = patch_count(len(idx), patch_size)
    if P == 1:
        labels[idx] = 0
        return labels
    try:
        import pymetis
    except ImportError:
        return _fallback_labels(labels, idx, V_for_fallback, P)
    A = adjacency(F, m)[idx][:, idx].tocsr()
    A.sort_indices()
    opts = pymetis.Options()
    opts.seed = int(seed) % (2**31)
    graph = pymetis.CSRAdjacency(A.indptr.astype(np.int64), A.indices.astype(np.int64))
    _, parts = pymetis.part_graph(P, adjacency=graph, options=opts)
    parts = np.asarray(parts, dtype=np.int64)
    _, compact = np.unique(parts, return_inverse=True)
    labels[idx] = compact.astype(np.int32)
    return labels


def _fallback_labels(labels: np.ndarray, idx: np.ndarray, V: np.ndarray | None,
                     P: int) -> np.ndarray:
    """Recursive inertial bisection of the referenced vertices into P parts."""
    if V is None:
        raise ImportError("pymetis is not installed and no vertex positions were given "
                          "for the geometric fallback partitioner")
    parts = np.zeros(len(idx), dtype=np.int64)
    stack = [(np.arange(len(idx)), P, 0)]
    while stack:
        members, count, first = stack.pop()
        if count == 1:
            parts[members] = first
            continue
        X = V[idx[members]] - V[idx[members]].mean(axis=0)
        axis = np.linalg.svd(X, full_matrices=False)[2][0]
        order = members[np.argsort(X @ axis, kind="stable")]
        left = count // 2
        cut = int(round(len(order) * left / count))
        stack.append((order[:cut], left, first))
        stack.append((order[cut:], count - left, first + left))
    labels[idx] = parts.astype(np.int32)
    return labels


def submesh_edges(E: np.ndarray, labels: np.ndarray) -> list[np.ndarray]:
    """Split global edges (e, 2) into per-sub-mesh edges with both ends in the same part.

    Returns, per label p, an (e_p, 2) array of *global* vertex indices.
    """
    la, lb = labels[E[:, 0]], labels[E[:, 1]]
    keep = (la == lb) & (la >= 0)
    E, la = E[keep], la[keep]
    order = np.argsort(la, kind="stable")
    E, la = E[order], la[order]
    P = int(labels.max()) + 1
    bounds = np.searchsorted(la, np.arange(P + 1))
    return [E[bounds[p] : bounds[p + 1]] for p in range(P)]


def submesh_vertices(labels: np.ndarray) -> list[np.ndarray]:
    """Per label p, the sorted global indices of its vertices."""
    order = np.argsort(labels, kind="stable")
    sorted_labels = labels[order]
    P = int(labels.max()) + 1
    bounds = np.searchsorted(sorted_labels, np.arange(P + 1))
    return [order[bounds[p] : bounds[p + 1]] for p in range(P)]


def local_laplacian(vertices: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Dense combinatorial Laplacian L = D − A (n, n) of a sub-mesh (SPEC §2 step 2).

    ``vertices`` (n,) global indices (sorted), ``edges`` (e, 2) global indices inside it.
    """
    n = len(vertices)
    loc = np.searchsorted(vertices, edges)
    A = sp.coo_matrix(
        (np.ones(2 * len(loc)), (np.concatenate([loc[:, 0], loc[:, 1]]),
                                 np.concatenate([loc[:, 1], loc[:, 0]]))),
        shape=(n, n),
    ).toarray()
    return np.diag(A.sum(axis=1)) - A
