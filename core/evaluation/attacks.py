"""Attacks on triangle meshes (SPEC §4), as pure, seeded numpy functions.

Every attack has the signature ``fn(V, F, level, seed) -> (V', F')``:

* ``V`` is an ``(m, 3)`` float array of vertex positions, ``F`` a ``(t, 3)`` integer
  array of vertex indices; both are read, never modified. The result is a pair of new
  arrays, ``V'`` float64 ``(m', 3)`` and ``F'`` int64 ``(t', 3)``.
* ``level`` is the attack's strength in the unit given in its docstring and in
  :data:`ATTACKS`; attacks with a single strength ignore it.
* ``seed`` seeds a ``numpy.random.default_rng``; the same seed gives the same result,
  deterministic attacks ignore it.

d̄ ("dbar") is the mean distance of the referenced vertices to their centroid, the
amplitude unit of the standard benchmark (Wang, Lavoué, Denis, Baskurt, SMI 2010).

Unreferenced vertices (no face uses them; stanford-bunny has 1,113) take no part in
any neighbourhood or spectral computation: smoothing, noise, quantization and spectral
compression leave them exactly where they are, and they do not count in d̄, the
bounding box or the cropping fraction. Whole-object transforms (similarity,
anisotropic) move them with the rest, as a transform of the file would; reordering
permutes them; cropping keeps them.

√3 subdivision is here (numpy: MeshLab has no √3 filter). The pymeshlab attacks
(simplification, midpoint/Loop/butterfly subdivision, retopology, noise or smoothing
then simplification) live in ``meshlab_filters.attacks``, which also has
``run_attack`` over every attack and the full level table ``ATTACK_LEVELS``.
"""

from __future__ import annotations

import hashlib
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from meshmark.errors import MeshError, MeshmarkError
from meshmark.mesh import adjacency, mean_centroid_distance, referenced_mask

__all__ = [
    "ATTACKS",
    "AttackSpec",
    "Mesh",
    "anisotropic",
    "anisotropic_matrix",
    "coerce_mesh",
    "cropping",
    "dbar",
    "gaussian_noise",
    "noise",
    "number_level",
    "pair_level",
    "quantization",
    "reordering",
    "similarity",
    "smooth_then_crop",
    "smoothing",
    "spectral_compression",
    "sqrt3_subdivision",
    "umbrella_smoothing",
]

Mesh = tuple[np.ndarray, np.ndarray]

#: Up to this many referenced vertices, spectral compression uses a dense full
#: eigendecomposition (numpy.linalg.eigh, O(n³), ~8 n² bytes twice: 0.6 GB at 6,000).
#: Above 5,000 so that the benchmark's models simplified to 10,000 faces (5,002
#: vertices) take one dense solve (about a minute, memoised for every r) instead of a
#: sparse one per r of up to 1,500 functions (several minutes each).
DENSE_EIGH_MAX_VERTICES = 6000
#: Above DENSE_EIGH_MAX_VERTICES, at most this many basis functions go through the sparse
#: shift-invert eigensolver (its cost grows like n r², so large r is slow).
SPARSE_EIGSH_MAX_R = 1500
#: A RuntimeWarning (slow) above this many basis functions on the sparse path.
SPARSE_EIGSH_WARN_R = 500
#: Beyond SPARSE_EIGSH_MAX_R, dense eigh is still used up to this many vertices; above
#: it the attack is refused (simplify first: the paper uses 10,000 faces).
DENSE_EIGH_HARD_LIMIT = 10000
#: Most smoothing iterations an attack runs (a level is untrusted input: 1e12 iterations
#: would run for days). The benchmark's largest is 50.
MAX_ITERATIONS = 10000


# --------------------------------------------------------------------------- helpers


def coerce_mesh(V: np.ndarray, F: np.ndarray) -> Mesh:
    """Float64 (m, 3) / int64 (t, 3) copies of (V, F), checked: shapes, indices, finite.

    Raises MeshError. Lighter than ``meshmark.mesh.validate_mesh``: degenerate faces
    and zero-size meshes are allowed (an attack may produce or receive them).
    """
    V = np.array(V, dtype=np.float64, copy=True)
    F = np.array(F, copy=True)
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"vertices must be an (m, 3) array, got shape {V.shape}")
    if F.size == 0:
        F = F.reshape(0, 3)
    if F.ndim != 2 or F.shape[1] != 3:
        raise MeshError(f"faces must be a (t, 3) array of vertex indices, got shape {F.shape}")
    if F.size and not np.issubdtype(F.dtype, np.integer):
        if not np.all(np.equal(np.mod(F, 1), 0)):
            raise MeshError("face indices must be integers")
    F = F.astype(np.int64)
    if F.size and (F.min() < 0 or F.max() >= len(V)):
        raise MeshError(f"face indices must lie in [0, {len(V) - 1}]")
    if not np.all(np.isfinite(V)):
        raise MeshError("vertex coordinates contain NaN or infinity")
    return V, F


def dbar(V: np.ndarray, F: np.ndarray) -> float:
    """Mean distance of the referenced vertices to their centroid (length units of V).

    Falls back to all vertices when no face references any.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    mask = referenced_mask(F, len(V)) if F.size else np.ones(len(V), dtype=bool)
    if not mask.any():
        return 0.0
    return mean_centroid_distance(V, mask)


def number_level(level: Any, name: str, *, lo: float = 0.0, integer: bool = False,
                 hi: float = math.inf) -> float:
    """``level`` as a float, checked finite, in [lo, hi] and (if asked) integral; else
    MeshmarkError naming the range."""
    try:
        x = float(level)
    except (TypeError, ValueError, OverflowError):
        raise MeshmarkError(f"{name}: level must be a number, got {level!r}") from None
    if not math.isfinite(x) or x < lo or x > hi:
        valid = f"in [{lo:g}, {hi:g}]" if math.isfinite(hi) else f">= {lo:g}"
        raise MeshmarkError(f"{name}: level must be a finite number {valid}, got {level!r}")
    if integer and x != int(x):
        raise MeshmarkError(f"{name}: level must be an integer, got {level!r}")
    return x


def pair_level(level: Any, name: str) -> tuple[float, float]:
    """A two-number level from a pair of numbers or the text "a,b"; else MeshmarkError."""
    if isinstance(level, str):
        level = level.replace(";", ",").split(",")
    try:
        a, b = level
        return float(a), float(b)
    except (TypeError, ValueError):
        raise MeshmarkError(
            f"{name}: level must be a pair of numbers like (7, 10) or '7,10', got {level!r}"
        ) from None


# --------------------------------------------------------------------------- noise


def noise(V: np.ndarray, F: np.ndarray, level: float = 0.1, seed: int = 0) -> Mesh:
    """Uniform additive noise (standard benchmark).

    Each coordinate of each referenced vertex gets an independent offset drawn
    uniformly from [−A·d̄, +A·d̄], with A = ``level`` / 100 (``level`` in percent of d̄;
    benchmark levels 0.05, 0.10, 0.30, 0.50). Faces unchanged.
    """
    V, F = coerce_mesh(V, F)
    a = number_level(level, "noise") / 100.0 * dbar(V, F)
    mask = referenced_mask(F, len(V))
    rng = np.random.default_rng(seed)
    V[mask] += rng.uniform(-a, a, size=(int(mask.sum()), 3))
    return V, F


def gaussian_noise(V: np.ndarray, F: np.ndarray, level: float = 0.0095, seed: int = 0) -> Mesh:
    """Additive Gaussian noise (the paper's §4.2.1, tables 3, figs. 15, 18, 21).

    Each coordinate of each referenced vertex gets an independent N(0, σ²) offset with
    σ = ``level`` · d̄, i.e. ``level`` is the standard deviation as a *fraction* (not a
    percentage) of d̄.

    Reading of the paper: it labels its noise levels both "σ²" (table 3, figs. 15, 18)
    and "standard deviations" (text of §4.3, fig. 21) without saying relative to what.
    We read every one of its numbers (0.0025 … 0.017) as σ/d̄, the text's "standard
    deviation" on a scale-free unit; so level 0.01 ≈ σ of 1 % of d̄, the same order as
    the benchmark's strongest uniform noise (0.5 % → σ = 0.29 % of d̄).
    """
    V, F = coerce_mesh(V, F)
    s = number_level(level, "gaussian_noise") * dbar(V, F)
    mask = referenced_mask(F, len(V))
    rng = np.random.default_rng(seed)
    V[mask] += rng.normal(0.0, 1.0, size=(int(mask.sum()), 3)) * s
    return V, F


# --------------------------------------------------------------------------- smoothing


def _laplacian_smooth(V: np.ndarray, F: np.ndarray, iterations: int, lam: float) -> np.ndarray:
    """``iterations`` steps of x ← x + λ (mean of 1-ring neighbours − x), uniform weights.

    Vertices without neighbours (unreferenced) stay where they are.
    """
    A = adjacency(F, len(V))
    deg = np.asarray(A.sum(axis=1)).ravel()
    has = deg > 0
    inv = np.zeros_like(deg)
    inv[has] = 1.0 / deg[has]
    P = sp.diags(inv) @ A  # row-stochastic on vertices with neighbours, zero rows elsewhere
    X = V.copy()
    for _ in range(iterations):
        X[has] += lam * ((P @ X)[has] - X[has])
    return X


def smoothing(V: np.ndarray, F: np.ndarray, level: int = 10, seed: int = 0) -> Mesh:
    """Uniform Laplacian smoothing, λ = 0.1 (standard benchmark).

    ``level`` = number of iterations (benchmark levels 5, 10, 30, 50); 0 is the identity.
    Deterministic (``seed`` ignored). Faces unchanged.
    """
    V, F = coerce_mesh(V, F)
    n = int(number_level(level, "smoothing", integer=True, hi=MAX_ITERATIONS))
    return _laplacian_smooth(V, F, n, 0.1), F


def umbrella_smoothing(V: np.ndarray, F: np.ndarray, level: int = 10, seed: int = 0) -> Mesh:
    """Umbrella-operator smoothing, λ = 1: each vertex moves to its neighbours' centroid.

    The paper's "Laplacian filter" (tables 2 and 5, figs. 15, 18–20). ``level`` =
    iterations (Jacobi updates: all vertices at once). Deterministic. Faces unchanged.
    """
    V, F = coerce_mesh(V, F)
    n = int(number_level(level, "umbrella_smoothing", integer=True, hi=MAX_ITERATIONS))
    return _laplacian_smooth(V, F, n, 1.0), F


# --------------------------------------------------------------------------- quantization


def quantization(V: np.ndarray, F: np.ndarray, level: int = 10, seed: int = 0) -> Mesh:
    """Coordinate quantization to R bits per axis over the bounding box (benchmark).

    ``level`` = R (benchmark levels 11, 10, 9, 8, 7). On each axis the bounding box
    [lo, hi] of the referenced vertices is cut into 2^R evenly spaced values
    lo + k (hi − lo) / (2^R − 1), k = 0 … 2^R − 1, and each coordinate snaps to the
    nearest one, so at most 2^R distinct values per axis. Deterministic.
    """
    V, F = coerce_mesh(V, F)
    R = int(number_level(level, "quantization", lo=1, integer=True))
    if R > 52:
        raise MeshmarkError(f"quantization: at most 52 bits per axis, got {R}")
    mask = referenced_mask(F, len(V))
    if not mask.any():
        return V, F
    P = V[mask]
    lo, hi = P.min(axis=0), P.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    steps = float(2**R - 1)
    q = np.rint((P - lo) / span * steps)
    V[mask] = lo + q / steps * span
    return V, F


# --------------------------------------------------------------------------- transforms


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly distributed 3×3 rotation (Haar measure on SO(3)) via QR."""
    Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q * np.sign(np.diag(R))
    if np.linalg.det(Q) < 0:
        Q[:, 0] = -Q[:, 0]
    return Q


def similarity(V: np.ndarray, F: np.ndarray, level: Any = None, seed: int = 0) -> Mesh:
    """Random similarity transform (standard benchmark); ``level`` ignored.

    x' = s R (x − c) + c + t with c the centroid of the referenced vertices, R a
    uniformly random rotation, t uniform in [−5 d̄, +5 d̄]³ and s log-uniform in
    [0.1, 10] (so shrinking and growing are equally likely), all from ``seed``.
    Applies to every vertex (a transform of the whole file). Faces unchanged.
    """
    V, F = coerce_mesh(V, F)
    rng = np.random.default_rng(seed)
    R = _random_rotation(rng)
    d = dbar(V, F)
    t = rng.uniform(-5.0 * d, 5.0 * d, size=3)
    s = float(10.0 ** rng.uniform(-1.0, 1.0))
    mask = referenced_mask(F, len(V))
    c = V[mask].mean(axis=0) if mask.any() else np.zeros(3)
    return s * (V - c) @ R.T + c + t, F


def anisotropic_matrix(z_scale: float = 2.0, angle_deg: float = 20.0) -> np.ndarray:
    """3×3 matrix M = R_y(angle) · diag(1, 1, z_scale): scale in Z, then rotate about Y."""
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    Ry = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return Ry @ np.diag([1.0, 1.0, z_scale])


def anisotropic(V: np.ndarray, F: np.ndarray, level: Any = None, seed: int = 0) -> Mesh:
    """The paper's geometric attack (§4.2.3, fig. 16a): ×2 in Z, then 20° about Y.

    x' = M x with M = :func:`anisotropic_matrix` (), about the coordinate origin, applied
    to every vertex. ``level`` and ``seed`` ignored. Faces unchanged.
    """
    V, F = coerce_mesh(V, F)
    return V @ anisotropic_matrix().T, F


# --------------------------------------------------------------------------- topology


def _random_unit_vector(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def cropping(V: np.ndarray, F: np.ndarray, level: float = 10.0, seed: int = 0) -> Mesh:
    """Cut the mesh with a plane, removing ``level`` % of the referenced vertices.

    The plane normal n is a uniformly random unit vector drawn from ``seed``; the
    referenced vertices are ranked by x·n and the round(level/100 · m_ref) highest go
    (ties broken by index), i.e. the plane sits at that quantile. Faces touching a
    removed vertex go too; the remaining vertices (including any unreferenced ones,
    and any that lost all their faces) are compacted in their original order and
    the faces re-indexed. ``level`` in percent, 0 ≤ level < 100 (benchmark 10, 30, 50).
    """
    V, F = coerce_mesh(V, F)
    p = number_level(level, "cropping")
    if p >= 100.0:
        raise MeshmarkError(f"cropping: level must be a percentage below 100, got {level!r}")
    rng = np.random.default_rng(seed)
    n = _random_unit_vector(rng)
    ref = np.flatnonzero(referenced_mask(F, len(V)))
    k = int(round(p / 100.0 * len(ref)))
    keep = np.ones(len(V), dtype=bool)
    if k > 0:
        order = np.argsort(-(V[ref] @ n), kind="stable")
        keep[ref[order[:k]]] = False
    F = F[keep[F].all(axis=1)]
    new_index = np.cumsum(keep) - 1
    return V[keep], new_index[F]


def reordering(V: np.ndarray, F: np.ndarray, level: Any = None, seed: int = 0) -> Mesh:
    """Random permutation of the vertex order and the face order (benchmark).

    Also rotates each face's corner order cyclically by a random 0, 1 or 2 steps, which
    keeps its orientation. The geometry is unchanged: new vertex i is old vertex
    ``perm[i]``. ``level`` ignored.
    """
    V, F = coerce_mesh(V, F)
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(V))
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(V))
    F = inv[F][rng.permutation(len(F))]
    shift = rng.integers(0, 3, size=len(F))
    cols = (np.arange(3)[None, :] + shift[:, None]) % 3
    F = np.take_along_axis(F, cols, axis=1)
    return V[perm], F


# --------------------------------------------------------------------------- spectral


# The last eigenbasis computed, by Laplacian: the benchmark compresses one mesh at several
# r and the copies of every scheme, which share the connectivity (the mark moves only
# positions). A 5,000-vertex dense solve takes about a minute on one core, a sparse one
# with r = 1,500 on 10,000 vertices two to four; a later request for fewer functions of
# the same Laplacian is served by the first columns of the larger basis (the r smallest
# eigenvectors of a converged solve, equal to a fresh solve's up to the solver's
# tolerance and the choice of basis inside a repeated eigenvalue).
_BASIS_CACHE: dict[str, np.ndarray] = {}


def _laplacian_digest(L: sp.csr_matrix) -> str:
    h = hashlib.sha256()
    for part in (np.asarray(L.shape), L.indptr, L.indices, L.data):
        h.update(np.ascontiguousarray(part).tobytes())
    return h.hexdigest()


def _remember(digest: str, B: np.ndarray) -> np.ndarray:
    _BASIS_CACHE.clear()
    _BASIS_CACHE[digest] = B
    return B


def _smallest_eigenvectors(L: sp.csr_matrix, r: int) -> np.ndarray:
    """(n, r): the eigenvectors of the symmetric PSD matrix L with the r smallest eigenvalues.

    Dense ``numpy.linalg.eigh`` on small matrices (or r too large for Lanczos, up to
    :data:`DENSE_EIGH_HARD_LIMIT`); otherwise ``eigsh`` in shift-invert mode with σ
    slightly below 0 (L − σI is positive definite, so its factorisation exists even
    with L's zero eigenvalues) and a fixed start vector. The last basis is memoised
    (``_BASIS_CACHE``).
    """
    L = L.tocsr()
    n = L.shape[0]
    dense = n <= DENSE_EIGH_MAX_VERTICES or r > SPARSE_EIGSH_MAX_R
    if dense and n > DENSE_EIGH_HARD_LIMIT:  # refused whatever is memoised
        raise MeshmarkError(
            f"spectral_compression: r = {r} basis functions on {n} vertices is too "
            f"large (limit {SPARSE_EIGSH_MAX_R} above {DENSE_EIGH_HARD_LIMIT} vertices); "
            "simplify the mesh first (the paper uses 10,000 faces) or use a smaller r"
        )
    digest = _laplacian_digest(L)
    cached = _BASIS_CACHE.get(digest)
    if cached is not None and cached.shape[1] >= r:
        return cached[:, :r]
    if dense:
        return _remember(digest, np.linalg.eigh(L.toarray())[1])[:, :r]
    if r > SPARSE_EIGSH_WARN_R:
        warnings.warn(
            f"spectral_compression: {r} eigenvectors of a {n}-vertex Laplacian; this is slow",
            RuntimeWarning,
            stacklevel=3,
        )
    v0 = np.random.default_rng(0).normal(size=n)
    sigma = -1e-3 * max(float(L.diagonal().mean()), 1e-12)
    w, B = spla.eigsh(L.tocsc(), k=r, sigma=sigma, which="LM", v0=v0)
    return _remember(digest, B[:, np.argsort(w)])


def spectral_compression(V: np.ndarray, F: np.ndarray, level: int = 500, seed: int = 0) -> Mesh:
    """Keep the r lowest-frequency global Laplacian basis functions (paper table 4, [16]).

    ``level`` = r. With L = D − A the combinatorial Laplacian over the referenced
    vertices of the whole mesh and B_r its r eigenvectors of smallest eigenvalue,
    V' = B_r B_rᵀ V on those vertices (unreferenced vertices untouched). r ≥ n_ref is
    the identity. Deterministic. Faces unchanged. Large r on big meshes is slow or
    refused (see the module constants); the paper first simplified large models to
    10,000 faces.
    """
    V, F = coerce_mesh(V, F)
    r = int(number_level(level, "spectral_compression", lo=1, integer=True))
    idx = np.flatnonzero(referenced_mask(F, len(V)))
    n = len(idx)
    if r >= n:
        return V, F
    local = np.full(len(V), -1, dtype=np.int64)
    local[idx] = np.arange(n)
    A = adjacency(local[F], n)
    L = sp.diags(np.asarray(A.sum(axis=1)).ravel()) - A
    B = _smallest_eigenvectors(L.tocsr(), r)
    P = V[idx]
    V[idx] = B @ (B.T @ P)
    return V, F


# --------------------------------------------------------------------------- subdivision


def sqrt3_subdivision(V: np.ndarray, F: np.ndarray, level: Any = None, seed: int = 0) -> Mesh:
    """One step of Kobbelt's √3 subdivision (SIGGRAPH 2000); MeshLab has no √3 filter.

    Inserts each face's centroid (new vertices m … m+t−1, in face order), joins it to
    the face's corners, flips every original interior edge (shared by exactly two
    faces with opposite orientation) and relaxes each original interior vertex of
    valence k: p ← (1 − β) p + β · mean(neighbours), β = (4 − 2 cos(2π/k)) / 9.
    Boundary and non-manifold edges are not flipped (their triangle stays split) and
    vertices on them not relaxed. Gives exactly 3t faces. ``level``, ``seed`` ignored.
    """
    V, F = coerce_mesh(V, F)
    m, t = len(V), len(F)
    if t == 0:
        return V, F
    C = V[F].mean(axis=1)
    c = m + np.arange(t)
    # half-edges: face f, directed edge (F[f, j], F[f, j+1])
    hf = np.repeat(np.arange(t), 3)
    a = F.ravel()
    b = F[:, [1, 2, 0]].ravel()
    key = np.minimum(a, b) * np.int64(m) + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    start = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    count = np.diff(np.r_[start, len(ks)])
    pair_start = start[count == 2]
    h1, h2 = order[pair_start], order[pair_start + 1]
    opposite = (a[h1] == b[h2]) & (b[h1] == a[h2])
    h1, h2 = h1[opposite], h2[opposite]
    flipped = np.zeros(3 * t, dtype=bool)
    flipped[h1] = flipped[h2] = True
    # flipped pair: half-edge h1 = (i → j) in face f, h2 = (j → i) in face g.
    # Quad i, c_g, j, c_f (counter-clockwise) gets the diagonal c_g–c_f.
    i, j = a[h1], b[h1]
    cf, cg = c[hf[h1]], c[hf[h2]]
    T_flip = np.concatenate([np.stack([i, cg, cf], 1), np.stack([cg, j, cf], 1)])
    keep = ~flipped
    T_keep = np.stack([a[keep], b[keep], c[hf[keep]]], 1)
    # relax the original vertices that only touch flipped (interior, manifold) edges
    A = adjacency(F, m)
    deg = np.asarray(A.sum(axis=1)).ravel()
    fixed = np.zeros(m, dtype=bool)
    fixed[a[keep]] = fixed[b[keep]] = True
    move = (deg > 0) & ~fixed
    k = deg[move]
    beta = (4.0 - 2.0 * np.cos(2.0 * np.pi / k)) / 9.0
    V_old = V.copy()
    V_old[move] = (1.0 - beta)[:, None] * V[move] + beta[:, None] * (A @ V)[move] / k[:, None]
    return np.vstack([V_old, C]), np.vstack([T_flip, T_keep]).astype(np.int64)


# --------------------------------------------------------------------------- combinations


def smooth_then_crop(V: np.ndarray, F: np.ndarray, level: Any = (7, 10.7), seed: int = 0) -> Mesh:
    """The paper's combined attack (§4.2.7, fig. 18a): umbrella smoothing, then cropping.

    ``level`` = (iterations, percent of vertices cropped), a pair or the text "7,10.7".
    The paper's fig. 18a removes 540 of 5,040 vertices (≈ 10.7 %) after 7 iterations
    (text) or 8 (caption). ``seed`` drives the cropping plane.
    """
    it, pct = pair_level(level, "smooth_then_crop")
    V1, F1 = umbrella_smoothing(V, F, it, seed)
    return cropping(V1, F1, pct, seed)


# --------------------------------------------------------------------------- table


@dataclass(frozen=True)
class AttackSpec:
    """One attack: its function, the levels of SPEC §4, and what a level means."""

    name: str
    function: Callable[..., Mesh]
    levels: tuple[Any, ...]
    unit: str
    description: str
    source: str  # "benchmark" (Wang et al. 2010), "paper" (2009 paper) or "extra"

    @property
    def default(self) -> Any:
        """The level used when none is given: the middle of the level list."""
        return self.levels[len(self.levels) // 2]


#: The numpy attacks, by name. ``meshlab_filters.attacks`` extends this set.
ATTACKS: dict[str, AttackSpec] = {
    s.name: s
    for s in [
        AttackSpec("noise", noise, (0.05, 0.10, 0.30, 0.50), "A, % of d̄",
                   "uniform noise in [-A·d̄, +A·d̄] per coordinate", "benchmark"),
        AttackSpec("smoothing", smoothing, (5, 10, 30, 50), "iterations",
                   "uniform Laplacian smoothing, λ = 0.1", "benchmark"),
        AttackSpec("quantization", quantization, (11, 10, 9, 8, 7), "R, bits per axis",
                   "2^R levels per axis over the bounding box", "benchmark"),
        AttackSpec("similarity", similarity, (None,), "–",
                   "random rotation, translation in ±5·d̄, scale in [0.1, 10]", "benchmark"),
        AttackSpec("cropping", cropping, (10, 30, 50), "% of vertices removed",
                   "remove the vertices beyond a seeded random plane", "benchmark"),
        AttackSpec("reordering", reordering, (None,), "–",
                   "random vertex, face and corner order", "benchmark"),
        AttackSpec("sqrt3_subdivision", sqrt3_subdivision, (None,), "–",
                   "one step of √3 subdivision (the benchmark's third kind)", "benchmark"),
        AttackSpec("umbrella_smoothing", umbrella_smoothing, (7, 10, 13, 15, 18, 30),
                   "iterations", "umbrella smoothing, λ = 1 (to the neighbours' centroid)",
                   "paper"),
        AttackSpec("spectral_compression", spectral_compression, (200, 300, 500, 1000, 1500),
                   "r, basis functions kept",
                   "keep the r lowest global Laplacian basis functions", "paper"),
        AttackSpec("gaussian_noise", gaussian_noise, (0.0025, 0.0035, 0.0095, 0.013, 0.017),
                   "σ, fraction of d̄", "Gaussian noise N(0, (σ·d̄)²) per coordinate", "paper"),
        AttackSpec("anisotropic", anisotropic, (None,), "–",
                   "scale ×2 in Z, then rotate 20° about Y", "paper"),
        AttackSpec("paper_cropping", cropping, (11.9, 41.8), "% of vertices removed",
                   "cropping by vertex count as in the paper: 600 of 5,040 (Max Planck, "
                   "fig. 17a) and 1,700 of 4,067 (elephant, fig. 19)", "paper"),
        AttackSpec("smooth_then_crop", smooth_then_crop, ((7, 10.7), (8, 10.7)),
                   "(iterations, % of vertices)", "umbrella smoothing, then cropping", "paper"),
    ]
}
