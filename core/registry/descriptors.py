"""Global shape descriptors used to find a suspect mesh's original in the owner registry.

Paper §3.2 matches a suspect to its original by the *global geodesic shape distribution*:
the histogram of geodesic distances between random pairs of surface points. This module
computes that distribution, and two companions that make it robust to the attacks of
SPEC §4, as one fixed-length ``float32`` vector:

``geodesic``
    histogram of graph-geodesic distances d_g / mean(d_g) between area-weighted random
    source points and every surface node (finite pairs only: geodesics between
    different connected components are infinite and are left out).
``euclidean``
    the same pairs, Euclidean distance d_e / mean(d_e) (the classic D2 distribution;
    it also covers pairs that lie on different components, e.g. ogre's 44 parts).
``ratio``
    histogram of d_e / d_g in [0, 1] over the finite pairs: scale-free without any
    normalisation, so it does not move when cropping biases the means.

Decisions (written down as SPEC §1 asks):

* **Resolution independence.** Simplification, subdivision and remeshing change the
  vertex set, and noise makes edge paths zig-zag. The surface is therefore first
  clustered on a regular grid whose cell size comes from the surface area
  (``cell = sqrt(area / target_nodes)``); each occupied cell becomes one node at the
  area-weighted centroid of its vertices, carrying their area, and mesh edges become
  node edges. The geodesic is the shortest path over that graph (``scipy.sparse.csgraph
  .dijkstra`` from the sampled sources), weighted by Euclidean edge length. This also
  welds duplicated vertices (triangle soups, seams) and bounds the cost on big meshes.
* **Sampling.** Sources are drawn with probability proportional to node area, targets
  are all nodes weighted by their area, so the histogram estimates the distribution
  over pairs of *surface points*, not of vertices. Seeded: same mesh + seed, same vector.
* **Scale.** Distances are divided by their (area-weighted) mean, which makes the
  descriptor invariant to similarity transforms; the ratio block needs no scale at all.
* **Comparison.** Each block is compared by the L1 distance between cumulative
  histograms (the 1-D earth mover's distance, in units of the normalised distance),
  and the blocks' distances are summed with the weights of :data:`BLOCK_WEIGHTS`.
* **Cropping.** A plane cut of 30 % changes every global distribution more than the
  difference between two similar models (measured: 29/60 correct top-1 on the shared
  meshes without this). The registry therefore stores, per original, the descriptor of
  the whole mesh plus those of the original cropped by planes in :data:`CROP_DIRECTIONS`
  Fibonacci-sphere directions at the fractions :data:`CROP_FRACTIONS`
  (:func:`augmented_descriptors`, rows of an (R, D) array). The crop rows are cut from the
  already clustered node graph, so they cost one Dijkstra pass each, no re-clustering.
  An entry's distance is ``min(d_whole, CROP_PENALTY_SCALE · min d_crop + CROP_PENALTY)``
  (:func:`entry_distance`): the penalty keeps cropped versions of *other* models from
  winning against an intact copy.
* **Cost.** Clustering is O(m log m) (a sort), Dijkstra is O(S · n log n) for S sources
  over n ≤ ``target_nodes``-ish nodes, so stanford-bunny takes well under a second.

Unreferenced vertices (no incident face) carry no area and take no part.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from ..errors import MeshError

DESCRIPTOR_VERSION = 1
"""Bumped whenever the vector's layout or meaning changes (stored next to it in the registry)."""

N_BINS = 64
"""Bins per histogram block."""

RANGE_MAX = 3.0
"""Normalised distances are histogrammed on [0, RANGE_MAX]; larger ones go to the last bin."""

BLOCKS = ("geodesic", "euclidean", "ratio")
"""Order of the blocks in the descriptor vector, each N_BINS long."""

BLOCK_WEIGHTS = np.array([1.0, 1.0, 1.0])
"""Weight of each block's earth mover's distance in :func:`descriptor_distance`."""

DESCRIPTOR_LENGTH = N_BINS * len(BLOCKS)

CROP_DIRECTIONS = 14
"""Number of plane normals (Fibonacci sphere) for the cropped registry rows."""

CROP_FRACTIONS = (0.1, 0.3, 0.5)
"""Fractions of the surface nodes removed by each plane (SPEC §4 cropping levels)."""

CROP_PENALTY = 0.01
"""Additive penalty on the best cropped-row distance (normalised-distance units)."""

CROP_PENALTY_SCALE = 1.0
"""Multiplicative penalty on the best cropped-row distance."""

RESIDUAL_SAMPLES = 20000
"""Surface points per side in :func:`alignment_residual`."""

RESIDUAL_AREA_RANGE = (0.3, 3.0)
"""Plausible area of the registered suspect relative to the original's (crop ... subdivision)."""

N_ROWS = 1 + CROP_DIRECTIONS * len(CROP_FRACTIONS)
"""Rows of :func:`augmented_descriptors`: the whole mesh first, then the crops."""


def face_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Triangle areas. V (m,3) float, F (t,3) int -> (t,) float64, in squared mesh units."""
    a = V[F[:, 1]] - V[F[:, 0]]
    b = V[F[:, 2]] - V[F[:, 0]]
    return 0.5 * np.linalg.norm(np.cross(a, b), axis=1)


def vertex_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Barycentric vertex areas (a third of each incident face). -> (m,) float64."""
    third = np.repeat(face_areas(V, F) / 3.0, 3)
    return np.bincount(F.ravel(), weights=third, minlength=len(V))


def _clean(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Float64 vertices and int64 faces with out-of-range or repeated indices removed."""
    V = np.asarray(V, dtype=np.float64).reshape(-1, 3)
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    ok = np.all((F >= 0) & (F < len(V)), axis=1)
    ok &= (F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])
    F = F[ok]
    if len(F) and not np.all(np.isfinite(V[np.unique(F)])):
        raise MeshError("mesh has non-finite coordinates on referenced vertices")
    return V, F


def cluster_surface(
    V: np.ndarray, F: np.ndarray, *, target_nodes: int = 6000
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grid-cluster a triangle surface into an area-weighted node graph.

    V (m,3) float, F (t,3) int (already cleaned). The cell size is
    ``sqrt(total area / target_nodes)``, so the node count follows the surface, not the
    vertex count. Returns ``(P, w, E)``: node positions (n,3) float64 in mesh units,
    node areas (n,) float64 (sum = total area), node edges (e,2) int64 with i < j.
    """
    area_v = vertex_areas(V, F)
    used = np.unique(F)
    total = float(area_v.sum())
    if total <= 0.0:
        raise MeshError("mesh has zero surface area")
    cell = np.sqrt(total / target_nodes)
    X = V[used]
    q = np.floor((X - X.min(axis=0)) / cell).astype(np.int64)
    dims = q.max(axis=0) + 1
    key = q[:, 0] + dims[0] * (q[:, 1] + dims[1] * q[:, 2])
    _, node_of_used = np.unique(key, return_inverse=True)
    n = int(node_of_used.max()) + 1
    node = np.full(len(V), -1, dtype=np.int64)
    node[used] = node_of_used
    w = np.bincount(node_of_used, weights=area_v[used], minlength=n)
    cnt = np.bincount(node_of_used, minlength=n).astype(np.float64)
    wt = area_v[used]
    P = np.empty((n, 3))
    for k in range(3):
        s_w = np.bincount(node_of_used, weights=wt * X[:, k], minlength=n)
        s_c = np.bincount(node_of_used, weights=X[:, k], minlength=n)
        P[:, k] = np.where(w > 0, s_w / np.where(w > 0, w, 1.0), s_c / cnt)
    e = node[np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])]
    e = np.sort(e, axis=1)
    e = e[e[:, 0] != e[:, 1]]
    E = np.unique(e[:, 0] * n + e[:, 1])
    E = np.stack([E // n, E % n], axis=1)
    return P, w, E


def pair_distances(
    P: np.ndarray, w: np.ndarray, E: np.ndarray, *, n_sources: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Geodesic and Euclidean distances from area-sampled sources to every node.

    P (n,3) node positions, w (n,) node areas, E (e,2) node edges. Sources are drawn
    without replacement with probability proportional to w. Returns ``(G, D, W)``, each
    (S, n): graph geodesics (``inf`` across components), Euclidean distances (mesh
    units), and pair weights (the target node's area; zero on the source itself).
    """
    n = len(P)
    rng = np.random.default_rng(seed)
    s = min(n_sources, int(np.count_nonzero(w > 0)))
    src = rng.choice(n, size=s, replace=False, p=w / w.sum())
    length = np.linalg.norm(P[E[:, 0]] - P[E[:, 1]], axis=1)
    length = np.maximum(length, 1e-12 * (length.max() if len(length) else 1.0) + 1e-300)
    graph = coo_matrix((length, (E[:, 0], E[:, 1])), shape=(n, n)).tocsr()
    G = dijkstra(graph, directed=False, indices=src)
    D = np.linalg.norm(P[src][:, None, :] - P[None, :, :], axis=2)
    W = np.broadcast_to(w, (s, n)).copy()
    W[np.arange(s), src] = 0.0
    return G, D, W


def _histogram(x: np.ndarray, weights: np.ndarray, hi: float) -> np.ndarray:
    """Weighted histogram of x on [0, hi] with N_BINS bins, overflow in the last bin, sum 1."""
    idx = np.clip((x / hi * N_BINS).astype(np.int64), 0, N_BINS - 1)
    h = np.bincount(idx, weights=weights, minlength=N_BINS)
    total = h.sum()
    return h / total if total > 0 else h


def graph_descriptor(
    P: np.ndarray, w: np.ndarray, E: np.ndarray, *, seed: int = 0, n_sources: int = 96
) -> np.ndarray:
    """Descriptor of a clustered surface graph (see :func:`cluster_surface` for shapes).

    Returns (DESCRIPTOR_LENGTH,) float32: the blocks of :data:`BLOCKS`, each a histogram
    of N_BINS bins summing to 1 (the geodesic and ratio blocks are all zero if no pair
    is finite).
    """
    G, D, W = pair_distances(P, w, E, n_sources=n_sources, seed=seed)
    G, D, W = G.ravel(), D.ravel(), W.ravel()
    fin = np.isfinite(G) & (W > 0) & (G > 0)
    mean_e = np.average(D, weights=W) if W.sum() > 0 else 1.0
    h_e = _histogram(D / mean_e, W, RANGE_MAX)
    if np.any(fin):
        g, d, wf = G[fin], D[fin], W[fin]
        h_g = _histogram(g / np.average(g, weights=wf), wf, RANGE_MAX)
        h_r = _histogram(np.minimum(d / g, 1.0), wf, 1.0 + 1e-9)
    else:
        h_g = np.zeros(N_BINS)
        h_r = np.zeros(N_BINS)
    return np.concatenate([h_g, h_e, h_r]).astype(np.float32)


def _surface_graph(V: np.ndarray, F: np.ndarray, target_nodes: int):
    V, F = _clean(V, F)
    if len(F) == 0:
        raise MeshError("mesh has no usable triangles")
    return cluster_surface(V, F, target_nodes=target_nodes)


def shape_descriptor(
    V: np.ndarray,
    F: np.ndarray,
    *,
    seed: int = 0,
    n_sources: int = 96,
    target_nodes: int = 6000,
) -> np.ndarray:
    """Geodesic + Euclidean shape-distribution descriptor of a triangle mesh.

    V (m,3) float vertex positions (any unit), F (t,3) int faces. Returns a
    (DESCRIPTOR_LENGTH,) float32 vector (see :func:`graph_descriptor`). Invariant to
    similarity transforms and vertex/face order; deterministic for a seed.
    Raises ``MeshError`` for a mesh without usable faces or with NaN coordinates.
    """
    P, w, E = _surface_graph(V, F, target_nodes)
    return graph_descriptor(P, w, E, seed=seed, n_sources=n_sources)


def fibonacci_directions(n: int) -> np.ndarray:
    """n roughly uniform unit vectors on the sphere -> (n,3) float64."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1.0 - 2.0 * i / n)
    theta = np.pi * (1.0 + 5.0**0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)


def _subgraph(P: np.ndarray, w: np.ndarray, E: np.ndarray, keep: np.ndarray):
    index = np.full(len(P), -1, dtype=np.int64)
    index[keep] = np.arange(int(keep.sum()))
    e = index[E]
    return P[keep], w[keep], e[np.all(e >= 0, axis=1)]


def augmented_descriptors(
    V: np.ndarray, F: np.ndarray, *, seed: int = 0, n_sources: int = 96,
    target_nodes: int = 6000,
) -> np.ndarray:
    """Registry rows of an original: (N_ROWS, DESCRIPTOR_LENGTH) float32.

    Row 0 is :func:`shape_descriptor` of the whole mesh; then, for each of the
    :data:`CROP_DIRECTIONS` directions and each fraction f of :data:`CROP_FRACTIONS`, the
    descriptor of the surface with the fraction f of its nodes farthest along that
    direction removed (SPEC §4 cropping: the vertices beyond a plane).
    """
    P, w, E = _surface_graph(V, F, target_nodes)
    rows = [graph_descriptor(P, w, E, seed=seed, n_sources=n_sources)]
    for direction in fibonacci_directions(CROP_DIRECTIONS):
        h = P @ direction
        for f in CROP_FRACTIONS:
            keep = h <= np.quantile(h, 1.0 - f)
            rows.append(graph_descriptor(*_subgraph(P, w, E, keep), seed=seed,
                                         n_sources=n_sources))
    return np.stack(rows)


def _surface_samples(
    V: np.ndarray, F: np.ndarray, n: int | None, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Face centroids and unit face normals of the faces with positive area.

    V (m,3), F (t,3). With ``n`` set and more faces than n, n faces are drawn without
    replacement with probability proportional to their area (seeded), so the samples are
    uniform over the surface. Returns ``(C (k,3), N (k,3))`` float64.
    """
    a = face_areas(V, F)
    ok = a > 0
    T = V[F[ok]]
    C = T.mean(axis=1)
    N = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    if n is not None and len(C) > n:
        pick = np.random.default_rng(seed).choice(len(C), size=n, replace=False,
                                                  p=a[ok] / a[ok].sum())
        C, N = C[pick], N[pick]
    return C, N


def alignment_residual(
    V_o: np.ndarray,
    F_o: np.ndarray,
    *,
    V_suspect: np.ndarray,
    F_suspect: np.ndarray,
    seed: int = 0,
    n_samples: int = RESIDUAL_SAMPLES,
) -> float:
    """How badly a suspect fits a candidate original after rigid registration (scale-free).

    The second identification stage (see module docstring, *Re-ranking*): the suspect
    (V_suspect (n,3), F_suspect (u,3)) is aligned onto the original (V_o (m,3), F_o (t,3)) by
    ``meshmark.alignment.registration.register_to`` (similarity only), then, in units of the
    original's area-weighted RMS radius,

    * ``a`` = mean point-to-plane distance from n_samples area-uniform suspect points to
      the nearest original face centroid (every suspect point lies on the original when the
      suspect is a copy, also a cropped one), and
    * ``b`` = median of the same from original points to the suspect (a crop of up to half
      the surface leaves it small; a wrong candidate leaves it large).

    Returns ``a + b`` (0 for an exact copy), or ``inf`` when the registration fails or
    maps the suspect to a surface with less than :data:`RESIDUAL_AREA_RANGE` [0] or more
    than [1] times the original's area (a registration that shrinks the suspect into a
    small patch of a wrong original would otherwise fit well).
    """
    from ..alignment.registration import register_to
    from ..errors import MeshmarkError

    V_s, F_s = _clean(V_suspect, F_suspect)
    V_o, F_o = _clean(V_o, F_o)
    area_o = float(face_areas(V_o, F_o).sum())
    if len(F_s) == 0 or area_o <= 0.0:
        return float("inf")
    try:
        X = register_to(V_o, F_o, V_suspect=V_s, F_suspect=F_s, allow_affine=False,
                        seed=seed).V
    except MeshmarkError:
        return float("inf")
    ratio = float(face_areas(X, F_s).sum()) / area_o
    if not (np.all(np.isfinite(X)) and RESIDUAL_AREA_RANGE[0] <= ratio <= RESIDUAL_AREA_RANGE[1]):
        return float("inf")
    C_o, N_o = _surface_samples(V_o, F_o, None, seed)
    C_s, N_s = _surface_samples(X, F_s, None, seed)
    Q_s, _ = _surface_samples(X, F_s, n_samples, seed)
    Q_o, _ = _surface_samples(V_o, F_o, n_samples, seed + 1)
    w = face_areas(V_o, F_o)
    centre = (V_o[F_o].mean(axis=1) * w[:, None]).sum(axis=0) / w.sum()
    radius = np.sqrt((w * ((V_o[F_o].mean(axis=1) - centre) ** 2).sum(axis=1)).sum() / w.sum())
    _, i = cKDTree(C_o).query(Q_s)
    a = np.abs(((Q_s - C_o[i]) * N_o[i]).sum(axis=1)).mean()
    _, j = cKDTree(C_s).query(Q_o)
    b = np.median(np.abs(((Q_o - C_s[j]) * N_s[j]).sum(axis=1)))
    return float((a + b) / radius)


def descriptor_distance(query: np.ndarray, database: np.ndarray) -> np.ndarray:
    """Dissimilarity of one descriptor to many, vectorised.

    query (D,) and database (N, D) float descriptors of :func:`shape_descriptor`.
    Returns (N,) float64: per block, the L1 distance between cumulative histograms times
    the bin width (earth mover's distance in normalised-distance units), weighted by
    :data:`BLOCK_WEIGHTS` and summed. 0 for identical descriptors; smaller is closer.
    """
    q = np.asarray(query, dtype=np.float32).reshape(len(BLOCKS), N_BINS)
    db = np.asarray(database, dtype=np.float32).reshape(-1, len(BLOCKS), N_BINS)
    widths = np.array([RANGE_MAX, RANGE_MAX, 1.0]) / N_BINS
    c = np.cumsum(db, axis=2, dtype=np.float32)  # float32 and in place: 1,000 x 43 rows < 0.1 s
    c -= np.cumsum(q, axis=1, dtype=np.float32)[None]
    np.abs(c, out=c)
    emd = c.sum(axis=2, dtype=np.float64) * widths[None]
    return emd @ BLOCK_WEIGHTS


def entry_distance(query: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Distance of a suspect to registry entries that store :func:`augmented_descriptors`.

    query (D,); rows (N, R, D) with row 0 the whole original and rows 1.. its crops.
    Returns (N,) float64: ``min(d_whole, CROP_PENALTY_SCALE · min_r d_crop_r +
    CROP_PENALTY)`` with d the :func:`descriptor_distance`. R = 1 means no crop rows.
    """
    rows = np.asarray(rows)
    n, r, size = rows.shape
    d = descriptor_distance(query, rows.reshape(n * r, size)).reshape(n, r)
    if r == 1:
        return d[:, 0]
    return np.minimum(d[:, 0], CROP_PENALTY_SCALE * d[:, 1:].min(axis=1) + CROP_PENALTY)
