"""Resampling an aligned suspect on the original's connectivity (extraction step (ii), §3.2).

Following the paper (and Cayre et al. [21]), a line is cast through every original vertex
along its normal, both ways, and the nearest crossing of the suspect surface within
``max_distance`` becomes the vertex's new position; no crossing means the vertex is *missing*
and keeps its original position.

**Same connectivity.** When the suspect has exactly the original's faces (an attack that only
moved vertices: noise, smoothing, quantisation, the watermark itself), vertex i of the suspect
*is* vertex i of the original, so the suspect vertices are returned as they are (the paper's
"same connectivity" case). Ray casting would keep only the normal component of each
displacement; the watermark displaces vertices along (1, 1, 1), mostly tangentially, so the
fast path keeps all of its energy where casting would keep about a third on average.

**Pieces of the original.** A re-ordered or cropped copy (even after smoothing or noise)
keeps the original's faces on its surviving vertices; ``match_vertices`` recovers that
correspondence exactly, by position or by growing it across faces, and extraction then
reads those vertices as in the same-connectivity case, tangential motion included.

**Default max_distance** = 4 × the original's mean edge length ``h̄``. Attacks the detector
survives move the surface by well under that: the noise levels of SPEC §4 (≤ 0.5 % of d̄ per
coordinate) are below h̄ on the test meshes (0.21 h̄ on stanford-bunny, 0.43 h̄ on igea), and
the lines of a 95 %-simplified copy cross it within 0.3 h̄ (99th percentile; bunny) to 2.2 h̄
(cow, left with 290 faces) of the original vertex. A larger bound lets rays from cropped-away
vertices of thin parts (ears, fingers, a few h̄ thick) hit the far side and report a wrong
position instead of *missing*.

The search is vectorised: every suspect triangle is covered by sample points (sub-triangle
centroids) no farther than ``h`` from any of its points, so a triangle crossed within distance
d of a vertex has a sample within d + h of it. The k nearest samples give candidate triangles
for a batched line/triangle test on (n, k) arrays (plane crossing + precomputed barycentric
dual vectors); a vertex is final once its k-th sample is
farther than (its best crossing, or max_distance) + h, else k grows for it alone.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

from ..errors import MeshError
from ..mesh import referenced_mask, unique_edges, vertex_normals
from .pose import same_faces

# Relative tolerance on barycentric coordinates, so that a line through a shared edge or
# vertex of two triangles still counts as a hit (of either).
_BARY_EPS = 1e-9
_K0 = 32
_K_MAX = 4096
_MAX_SUBDIV = 64
_CHUNK = 1 << 18  # candidate (vertex, triangle) pairs per batch


def mean_edge_length(V: np.ndarray, F: np.ndarray) -> float:
    """Mean length of the unique undirected edges of (V (m, 3), F (t, 3)), in V's units."""
    E = unique_edges(F)
    return float(np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1).mean())


def _triangle_samples(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> tuple[np.ndarray,
                                                                             np.ndarray, float]:
    """Sample points covering each triangle to within h; returns (points, face ids, h).

    h is the median over triangles of the largest centroid-to-corner distance. A triangle of
    radius r is split into n² similar sub-triangles (n = ⌈r / h⌉, capped), whose centroids are
    within r / n ≤ h of every point of their sub-triangle.
    """
    G = (A + B + C) / 3.0
    r = np.sqrt(np.max([((X - G) ** 2).sum(1) for X in (A, B, C)], axis=0))
    h = float(np.median(r))
    if not h > 0:
        h = float(r.max()) or 1.0
    n = np.clip(np.ceil(r / h).astype(np.int64), 1, _MAX_SUBDIV)
    pts, ids = [G[n == 1]], [np.flatnonzero(n == 1)]
    for k in np.unique(n[n > 1]):
        f = np.flatnonzero(n == k)
        # barycentric (u, v) of the sub-triangle centroids of a level-k split
        i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
        up = (i + j <= k - 1)
        dn = (i + j <= k - 2)
        uv = np.concatenate([
            np.stack([i[up] + 1 / 3, j[up] + 1 / 3], 1),
            np.stack([i[dn] + 2 / 3, j[dn] + 2 / 3], 1),
        ]) / k
        e1, e2 = (B[f] - A[f]), (C[f] - A[f])
        P = A[f][:, None] + uv[None, :, :1] * e1[:, None] + uv[None, :, 1:] * e2[:, None]
        pts.append(P.reshape(-1, 3))
        ids.append(np.repeat(f, len(uv)))
    # The cap leaves slivers under-covered; widen h to keep the search complete.
    h = max(h, float((r / n).max()))
    return np.concatenate(pts), np.concatenate(ids), h


def _triangle_frames(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """(t, 12) per-triangle data for line crossings: corner A, unit normal n, dual vectors.

    The dual vectors g1, g2 of the edges e1 = B - A, e2 = C - A give the barycentric
    coordinates of an in-plane point X as u = (X - A)·g1, v = (X - A)·g2, so a crossing costs
    a few dot products per (line, triangle) pair. Degenerate triangles get n = 0 (never hit).
    """
    e1, e2 = B - A, C - A
    nrm = np.cross(e1, e2)
    g11, g12, g22 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
    det = g11 * g22 - g12 * g12
    ok = det > 1e-24 * g11 * g22
    inv = np.divide(1.0, det, out=np.zeros_like(det), where=ok)
    g1 = (g22 * inv)[:, None] * e1 - (g12 * inv)[:, None] * e2
    g2 = (g11 * inv)[:, None] * e2 - (g12 * inv)[:, None] * e1
    n = np.where(ok[:, None], nrm, 0.0)
    n_len = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, n_len, out=np.zeros_like(n), where=n_len > 0)
    return np.hstack([A, n, g1, g2])


def _line_hits(O: np.ndarray, D: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Signed parameter t where lines O + t D cross triangles T; NaN where they do not.

    Shapes: O, D (n, 3); T (n, k, 12) from ``_triangle_frames``; returns (n, k). No t ≥ 0 test:
    the line is cast both ways.
    """
    A, n, g1, g2 = T[..., 0:3], T[..., 3:6], T[..., 6:9], T[..., 9:12]
    Ob, Db = O[:, None, :], D[:, None, :]
    nd = (n * Db).sum(-1)
    ok = np.abs(nd) > 1e-12 * np.linalg.norm(D, axis=1)[:, None]
    t = np.divide(((A - Ob) * n).sum(-1), nd, out=np.zeros_like(nd), where=ok)
    R = Ob + t[..., None] * Db - A
    u, v = (R * g1).sum(-1), (R * g2).sum(-1)
    ok &= (u >= -_BARY_EPS) & (v >= -_BARY_EPS) & (u + v <= 1.0 + _BARY_EPS)
    return np.where(ok, t, np.nan)


def _cast(
    O: np.ndarray, D: np.ndarray, tree: cKDTree, S_face: np.ndarray, T: np.ndarray,
    k: int, h: float, max_distance: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest crossing among the triangles of the k nearest samples, for (n, 3) lines O + t D.

    Returns (t (n,), NaN where none within max_distance; final (n,) bool): final when every
    sample that could belong to a nearer crossing was among the k (see the module docstring).
    """
    n = len(O)
    dist, idx = tree.query(O, k=k, distance_upper_bound=max_distance + h)
    dist, idx = dist.reshape(n, k), idx.reshape(n, k)
    valid = idx < len(S_face)
    f = S_face[np.where(valid, idx, 0)]
    t = _line_hits(O, D, T[f])
    # distance along the line, in units of the (possibly non-unit) direction
    dn = np.abs(t) * np.linalg.norm(D, axis=1)[:, None]
    dn[~valid | ~(dn <= max_distance)] = np.inf
    j = np.argmin(dn, axis=1)
    r = np.arange(n)
    found = np.isfinite(dn[r, j])
    t_best = np.where(found, t[r, j], np.nan)
    reach = np.where(found, dn[r, j], max_distance) + h
    return t_best, dist[:, -1] > reach


def remesh_onto(
    V_original: np.ndarray,
    F_original: np.ndarray,
    *,
    V_suspect: np.ndarray,
    F_suspect: np.ndarray,
    normals: np.ndarray | None = None,
    max_distance: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Resample the aligned suspect surface at the original's vertices.

    Args:
        V_original: (m, 3) original vertices.
        F_original: (t, 3) int original faces.
        V_suspect: (n, 3) suspect vertices, already in the original's frame (``register_to``).
        F_suspect: (u, 3) int suspect faces.
        normals: (m, 3) ray directions (need not be unit); default
            ``meshmark.mesh.vertex_normals`` of the original (area-weighted face normals,
            robust to open and non-manifold meshes).
        max_distance: largest accepted |distance| along the ray, original units; default
            4 × the original's mean edge length (see the module docstring).

    Returns:
        (V_hat (m, 3) float64, missing (m,) bool). Missing rows of V_hat are the original
        positions; unreferenced original vertices keep their position and are not missing.
        Same faces as the original ⇒ V_hat is the suspect's vertices (module docstring).
    """
    Vo = np.asarray(V_original, dtype=np.float64)
    Fo = np.asarray(F_original, dtype=np.int64)
    Vs = np.asarray(V_suspect, dtype=np.float64)
    Fs = np.asarray(F_suspect, dtype=np.int64)
    if Vo.ndim != 2 or Vo.shape[1] != 3 or Vs.ndim != 2 or Vs.shape[1] != 3:
        raise MeshError("vertex arrays must be (n, 3)")
    if Fo.ndim != 2 or Fo.shape[1] != 3 or Fs.ndim != 2 or Fs.shape[1] != 3:
        raise MeshError("face arrays must be (t, 3)")
    m = len(Vo)
    ref = referenced_mask(Fo, m)
    V_hat = Vo.copy()
    missing = np.zeros(m, dtype=bool)

    if same_faces(Fo, F_suspect=Fs, n_original=m, n_suspect=len(Vs)):
        V_hat[ref] = Vs[ref]
        return V_hat, missing
    if len(Fs) == 0:
        missing[ref] = True
        return V_hat, missing

    N = vertex_normals(Vo, Fo) if normals is None else np.asarray(normals, dtype=np.float64)
    if N.shape != Vo.shape:
        raise MeshError(f"normals must be ({m}, 3), got {N.shape}")
    if max_distance is None:
        max_distance = 4.0 * mean_edge_length(Vo, Fo)
    max_distance = float(max_distance)

    cast = np.flatnonzero(ref & (np.linalg.norm(N, axis=1) > 0))
    missing[ref] = True  # cleared below for every vertex that finds a crossing
    A, B, C = Vs[Fs[:, 0]], Vs[Fs[:, 1]], Vs[Fs[:, 2]]
    S, S_face, h = _triangle_samples(A, B, C)
    T = _triangle_frames(A, B, C)
    tree = cKDTree(S)
    O_all, D_all = Vo[cast], N[cast]
    best_t = np.full(len(cast), np.nan)

    todo = np.arange(len(cast))
    k = _K0
    while len(todo):
        kk = min(k, len(S))
        done = np.zeros(len(todo), dtype=bool)
        step = max(1, _CHUNK // kk)  # bounds the (rows, k, 3) temporaries
        for lo in range(0, len(todo), step):
            rows = todo[lo:lo + step]
            t_best, fin = _cast(O_all[rows], D_all[rows], tree, S_face, T, kk, h, max_distance)
            best_t[rows] = t_best
            done[lo:lo + step] = fin | (kk >= len(S)) | (k >= _K_MAX)
        todo = todo[~done]
        k *= 4

    hit = np.isfinite(best_t)
    rows = cast[hit]
    V_hat[rows] = O_all[hit] + best_t[hit, None] * D_all[hit]
    missing[rows] = False
    return V_hat, missing


# A suspect vertex counts as "the same vertex" as original vertex i when it lies within
# this fraction of i's shortest incident edge (in the original). Relative to each vertex's
# own neighbourhood, not to the mean edge of the whole mesh: a model of many parts at
# very different scales (a 1 mm bolt beside a 1 m hull) has small parts whose vertices
# are closer together than a global tolerance (ambiguous) and large parts whose light
# moves exceed it. Below 1/2, the balls of two adjacent vertices never overlap.
MATCH_TOLERANCE = 0.4
# Nearest original vertices looked at per suspect vertex for the per-vertex tolerance.
_MATCH_CANDIDATES = 8
# Share of the suspect's vertices a correspondence must reach. Growing across edges
# cannot reach a piece hanging on by one vertex (a cut through a bow tie); such few
# vertices are left out (their originals count as missing) rather than cast.
MIN_MATCHED = 0.9


def match_vertices(V_original: np.ndarray, F_original: np.ndarray, *, V_suspect: np.ndarray,
                   F_suspect: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Recover the vertex correspondence of a copy made of the original's own faces.

    Re-ordering and cropping (alone, or after noise, quantization, smoothing or a pose
    change that registration undid) keep the surviving vertices and faces of the
    original; ray casting would only approximate what is known exactly, and near a cut
    it hits the far side of thin parts. The correspondence is found by position (each
    suspect vertex within ``MATCH_TOLERANCE`` of the shortest edge at a distinct
    original vertex) or, when an attack moved vertices farther than that, grown face by face from
    the faces that do match by position (``_grow_correspondence``). It is accepted only
    if it reaches ``MIN_MATCHED`` of the suspect's vertices and every suspect face on
    matched vertices is a face of the original.

    Returns (V_hat (m, 3), missing (m,) bool) — the suspect's own positions on the
    matched vertices, the original ones, flagged missing, elsewhere (unreferenced
    original vertices keep their position and are not missing) — or None.
    """
    used0 = referenced_mask(F_original, len(V_original))
    used1 = referenced_mask(F_suspect, len(V_suspect))
    n1 = int(used1.sum())
    if n1 == 0 or n1 > used0.sum():
        return None
    near, dist = _nearest_within_tolerance(V_original, F_original, V_suspect, used0)
    near = np.where(used1, near, -1)
    to_original = near
    if (near[used1] < 0).any() or len(np.unique(near[used1])) != n1:
        to_original = _grow_correspondence(F_original, F_suspect, near, dist,
                                           V_original=V_original, V_suspect=V_suspect)
        if to_original is None:
            return None
    mapped = np.flatnonzero(to_original >= 0)
    whole = (to_original[F_suspect] >= 0).all(axis=1)
    if len(mapped) < MIN_MATCHED * n1 or len(np.unique(to_original[mapped])) != len(mapped) \
            or not _faces_subset(to_original[F_suspect[whole]], F_original):
        return None
    V_hat = np.asarray(V_original, dtype=np.float64).copy()
    V_hat[to_original[mapped]] = V_suspect[mapped]
    missing = used0.copy()
    missing[to_original[mapped]] = False
    return V_hat, missing


def _nearest_within_tolerance(V_original: np.ndarray, F_original: np.ndarray,
                              V_suspect: np.ndarray, used0: np.ndarray
                              ) -> tuple[np.ndarray, np.ndarray]:
    """Each suspect vertex's original vertex by position: ((n,) int, -1 = none; (n,) float).

    Candidate i of suspect vertex v (among its ``_MATCH_CANDIDATES`` nearest referenced
    original vertices) qualifies when |v − V_i| ≤ ``MATCH_TOLERANCE`` × (shortest edge at
    i); the qualifying one of smallest relative distance |v − V_i| / tol_i wins. The
    second array is that relative distance (inf where none), dimensionless, which is what
    ``_grow_correspondence`` orders its seeds by.
    """
    Vo = np.asarray(V_original, dtype=np.float64)
    E = unique_edges(F_original)
    length = np.linalg.norm(Vo[E[:, 0]] - Vo[E[:, 1]], axis=1)
    shortest = np.full(len(Vo), np.inf)
    np.minimum.at(shortest, E[:, 0], length)
    np.minimum.at(shortest, E[:, 1], length)
    ids0 = np.flatnonzero(used0)
    tol = MATCH_TOLERANCE * shortest[ids0]
    k = min(_MATCH_CANDIDATES, len(ids0))
    dist, j = cKDTree(Vo[ids0]).query(np.asarray(V_suspect, dtype=np.float64), k=k,
                                      distance_upper_bound=float(tol.max()))
    dist, j = dist.reshape(len(V_suspect), k), j.reshape(len(V_suspect), k)
    valid = j < len(ids0)
    jj = np.where(valid, j, 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(valid, dist / tol[jj], np.inf)
    rel[~(rel <= 1.0)] = np.inf  # degenerate (zero-length) edges never qualify
    best = np.argmin(rel, axis=1)
    r = np.arange(len(V_suspect))
    found = np.isfinite(rel[r, best])
    return np.where(found, ids0[jj[r, best]], -1), np.where(found, rel[r, best], np.inf)


# Seeds of ``_grow_correspondence`` that may fail before it gives up.
MAX_FAILED_SEEDS = 32


def _grow_correspondence(F_original: np.ndarray, F_suspect: np.ndarray, near: np.ndarray,
                         dist: np.ndarray, *, V_original: np.ndarray | None = None,
                         V_suspect: np.ndarray | None = None) -> np.ndarray | None:
    """(n,) suspect → original vertex map grown across faces (-1 = not reached), or None.

    Seeds: suspect faces whose three vertices' nearest original vertices (``near``, -1 =
    none close; ``dist`` their distances) form an original face in the same orientation,
    closest first. From a matched face, the suspect face across each edge u→v (the one
    holding v→u) is matched to the original face holding V→U, which names the image of
    its third vertex. A contradiction (a vertex given two images, an image used twice, an
    edge the original lacks) discards that seed's whole growth — a seed can be wrong
    after an attack moved vertices by about an edge — and the next seed is tried;
    after ``MAX_FAILED_SEEDS`` failures the copy is taken as not made of the original's
    faces (None). With the positions given, separate parts that no seed reached are
    then matched by their connectivity (``_match_parts``).
    """
    third_o: dict[tuple[int, int], int] = {}
    for a, b, c in np.asarray(F_original, dtype=np.int64).tolist():
        third_o[a, b], third_o[b, c], third_o[c, a] = c, a, b
    faces = np.asarray(F_suspect, dtype=np.int64).tolist()
    third_s: dict[tuple[int, int], int] = {}
    for a, b, c in faces:
        third_s[a, b], third_s[b, c], third_s[c, a] = c, a, b
    img = np.asarray(near, dtype=np.int64).tolist()
    to_original = [-1] * len(img)
    taken: set[int] = set()

    def grow(a: int, b: int, c: int, seed: tuple[int, int, int] | None = None
             ) -> dict[int, int] | None:
        local = dict(zip((a, b, c), seed or (img[a], img[b], img[c]), strict=True))
        if any(to_original[v] >= 0 or t in taken for v, t in local.items()):
            return None
        used = set(local.values())
        stack = [(a, b), (b, c), (c, a)]
        while stack:
            u, v = stack.pop()
            w = third_s.get((v, u))  # the suspect face across edge u→v
            if w is None:
                continue
            target = third_o.get((local[v], local[u]))
            if target is None:
                return None  # a face across an edge the original does not have
            if w in local:
                if local[w] != target:
                    return None
                continue
            if to_original[w] >= 0 or target in taken or target in used:
                return None
            local[w] = target
            used.add(target)
            stack += [(u, w), (w, v)]  # the other edges of face (v, u, w)
        return local

    seeds = [(dist[a] + dist[b] + dist[c], a, b, c) for a, b, c in faces
             if min(img[a], img[b], img[c]) >= 0 and third_o.get((img[a], img[b])) == img[c]]
    failed = 0
    for _, a, b, c in sorted(seeds):
        if to_original[a] >= 0 or to_original[b] >= 0 or to_original[c] >= 0:
            continue
        local = grow(a, b, c)
        if local is None:
            failed += 1
            if failed > MAX_FAILED_SEEDS:
                return None
            continue
        for v, t in local.items():
            to_original[v] = t
            taken.add(t)
    if V_original is not None and V_suspect is not None:
        _match_parts(F_original, faces, np.asarray(V_original, dtype=np.float64),
                     np.asarray(V_suspect, dtype=np.float64), to_original, taken, grow)
    return np.asarray(to_original, dtype=np.int64)


# Largest part (vertices) that ``_match_parts`` matches by its connectivity alone: the
# search tries every face of each candidate part as the image of one suspect face.
MAX_PART_VERTICES = 300


def _match_parts(F_original: np.ndarray, faces: list[list[int]], V_original: np.ndarray,
                 V_suspect: np.ndarray, to_original: list[int], taken: set[int],
                 grow: Callable[..., dict[int, int] | None]) -> None:
    """Match whole separate parts that no seed reached, by connectivity (in place).

    A small part of a multi-part model can be moved by the mark or an attack by more
    than its own edges (the strength is relative to the whole model's diagonal), so
    none of its faces matches by position. A suspect part none of whose vertices is
    matched is paired with the untaken original parts of the same vertex and face
    counts: one of its faces is mapped onto every face (3 rotations) of each candidate
    and grown; of the complete, consistent growths the one of least squared distance
    |V_suspect − V_original|² wins (it also settles a part's symmetries). Parts above
    ``MAX_PART_VERTICES`` vertices are left out.
    """
    Fo = np.asarray(F_original, dtype=np.int64)
    Fs = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if not len(Fs):
        return
    n_o, n_s = len(V_original), len(V_suspect)
    parts_o = _face_parts(Fo, n_o)
    parts_s = _face_parts(Fs, n_s)
    by_size: dict[tuple[int, int], list[int]] = {}
    for q, (verts, fids) in enumerate(parts_o):
        if len(verts) <= MAX_PART_VERTICES and not any(t in taken for t in verts.tolist()):
            by_size.setdefault((len(verts), len(fids)), []).append(q)
    for verts, fids in parts_s:
        if len(verts) > MAX_PART_VERTICES or any(to_original[v] >= 0 for v in verts.tolist()):
            continue
        a, b, c = Fs[fids[0]].tolist()
        best: tuple[float, dict[int, int]] | None = None
        for q in by_size.get((len(verts), len(fids)), []):
            if any(t in taken for t in parts_o[q][0].tolist()):
                continue
            for A, B, C in Fo[parts_o[q][1]].tolist():
                for seed in ((A, B, C), (B, C, A), (C, A, B)):
                    local = grow(a, b, c, seed)
                    if local is None or len(local) != len(verts):
                        continue
                    src = np.fromiter(local.keys(), dtype=np.int64)
                    dst = np.fromiter(local.values(), dtype=np.int64)
                    err = float(((V_suspect[src] - V_original[dst]) ** 2).sum())
                    if best is None or err < best[0]:
                        best = (err, local)
        if best is not None:
            for v, t in best[1].items():
                to_original[v] = t
                taken.add(t)


def _face_parts(F: np.ndarray, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Connected parts of the faces F (t, 3) over n vertices: [(vertex ids, face ids)]."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]]])
    A = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, comp = connected_components(A, directed=False)
    face_comp = comp[F[:, 0]]
    used = np.zeros(n, dtype=bool)
    used[F.ravel()] = True
    out = []
    order = np.argsort(face_comp, kind="stable")
    bounds = np.flatnonzero(np.diff(face_comp[order])) + 1
    for fids in np.split(order, bounds):
        verts = np.unique(F[fids])
        out.append((verts, fids))
    return out


def _faces_subset(F: np.ndarray, F_original: np.ndarray) -> bool:
    """Is every face of F (as a vertex set) a face of F_original?"""
    a = np.sort(np.asarray(F, dtype=np.int64), axis=1)
    b = np.sort(np.asarray(F_original, dtype=np.int64), axis=1)
    both = np.unique(np.vstack([b, a]), axis=0, return_inverse=True)[1].ravel()
    return bool(np.isin(both[len(b):], both[:len(b)]).all())
