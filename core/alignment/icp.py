"""The search behind ``register_to`` for a suspect of another connectivity: initial
alignment from surface moments (24 signed axis permutations × a few scales), trimmed
point-to-plane similarity ICP, and the guarded affine stage (see
``meshmark.alignment.registration`` for the method and why each guard is there)."""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.linalg import LinAlgError, cho_factor, cho_solve
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from ..errors import MeshError
from ..mesh import face_normals, referenced_mask, vertex_normals

# Number of suspect points used while searching the initial hypotheses, and in the fine stage.
_COARSE_POINTS = 400
# Size of the subsampled original (and suspect) point sets of the coarse search: far-off
# hypotheses make k-d tree queries slow, and the search needs no detail.
_COARSE_TARGET = 4000
_FINE_POINTS = 20000
# Points per side in the bidirectional affine ICP, which needs a suspect k-d tree per step.
_AFFINE_POINTS = 3000
# Scales tried around the moment estimate; < 1 because a crop shrinks the suspect's spread.
_SCALE_FACTORS = (1.0, 0.8)
# The affine map must at least halve the similarity residual to be accepted (see module doc).
_AFFINE_GAIN = 0.5
# ... and the similarity residual must exceed this fraction of the bounding-box diagonal:
# below it the similarity already explains the suspect to round-off.
_AFFINE_MIN_RMS = 1e-9
# Similarity residual (fraction of the diagonal) above which the affine hypothesis search runs.
_STRETCH_RMS = 2e-3
# Largest per-axis stretch (relative to the similarity scale) an accepted affine map may have.
_MAX_STRETCH = 4.0


# ----------------------------------------------------------------------------- geometry helpers


def _unit(X: np.ndarray) -> np.ndarray:
    """Row-normalise (k, 3); zero rows stay zero."""
    n = np.linalg.norm(X, axis=1, keepdims=True)
    return np.divide(X, n, out=np.zeros_like(X), where=n > 0)


def _surface_moments(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Exact area-weighted centroid (3,), covariance (3, 3) and area of a triangle surface.

    Vertex moments would depend on the sampling density, which simplification changes.
    """
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    total = area.sum()
    if not total > 0:
        raise MeshError("mesh has zero surface area; cannot register it")
    s = a + b + c
    centroid = (area[:, None] * s).sum(0) / (3.0 * total)
    # ∫_T x xᵀ dA = A/12 (s sᵀ + a aᵀ + b bᵀ + c cᵀ)
    second = sum((area[:, None] * X).T @ X for X in (s, a, b, c)) / (12.0 * total)
    return centroid, second - np.outer(centroid, centroid), float(total)


def _volume_moments(
    V: np.ndarray, F: np.ndarray, apex: np.ndarray,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Centroid (3,) and covariance (3, 3) of the solid a closed surface bounds, or None.

    Unlike surface moments, solid moments are exactly covariant under affine maps (the
    Jacobian is constant), so whitening both meshes by them leaves only a rotation between a
    stretched suspect and the original. Signed tetrahedra from the area centroid make the
    result tolerant of small holes; None when the enclosed volume is ~0 (open sheets).
    apex: (3,) the area centroid of the surface.
    """
    a, b, c = V[F[:, 0]] - apex, V[F[:, 1]] - apex, V[F[:, 2]] - apex
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    total = vol.sum()
    span = np.ptp(V[np.unique(F)], axis=0).prod()
    if not abs(total) > 1e-6 * span:
        return None
    s = a + b + c  # the apex (origin) adds nothing to either sum
    centroid = (vol[:, None] * s).sum(0) / (4.0 * total)
    second = sum((vol[:, None] * X).T @ X for X in (s, a, b, c)) / (20.0 * total)
    cov = second - np.outer(centroid, centroid)
    if np.linalg.eigvalsh(cov).min() <= 0:
        return None
    return centroid + apex, cov


def _inv3(A: np.ndarray) -> np.ndarray:
    """Inverse of a 3×3 matrix by the adjugate.

    LAPACK calls on tiny matrices cost milliseconds each under OpenBLAS thread contention,
    and the hypothesis search makes hundreds of them.
    """
    adj = np.array([np.cross(A[1], A[2]), np.cross(A[2], A[0]), np.cross(A[0], A[1])]).T
    return adj / float(A[0] @ adj[:, 0])


def _solve_normal(J: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Least squares J x ≈ b via Cholesky on the normal equations (J has ≤ 12 scaled columns).

    Squaring the condition number is harmless: every caller iterates Gauss–Newton, which
    corrects an inexact step at the next iteration, and the columns are scaled to O(1).
    (np.linalg.solve/lstsq on these tiny systems measured 1–5 ms per call on a loaded
    2-core machine, against ~50 µs for cho_factor; the ICP loops make hundreds of calls.)
    """
    M = J.T @ J
    try:
        return cho_solve(cho_factor(M, check_finite=False), J.T @ b, check_finite=False)
    except LinAlgError:
        return np.linalg.lstsq(J, b, rcond=None)[0]


def _signed_permutations() -> list[np.ndarray]:
    """The 24 proper rotations that map coordinate axes onto ± coordinate axes."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            P = np.zeros((3, 3))
            P[np.arange(3), perm] = signs
            if np.linalg.det(P) > 0:
                out.append(P)
    return out


def _robust_threshold(d: np.ndarray, floor: float) -> float:
    """Outlier cut-off: 3 robust standard deviations (MAD about 0) of residuals ``d``."""
    return max(3.0 * 1.4826 * float(np.median(np.abs(d))), floor)


# ----------------------------------------------------------------------------- the target


@dataclass
class Target:
    """The original surface as points (vertices + face centroids) with unit normals."""

    P: np.ndarray
    N: np.ndarray
    tree: cKDTree
    diag: float


def make_target(V: np.ndarray, F: np.ndarray) -> Target:
    ref = referenced_mask(F, len(V))
    fn = face_normals(V, F)
    P = np.vstack([V[ref], V[F].mean(1)])
    N = np.vstack([vertex_normals(V, F)[ref], _unit(fn)])
    diag = float(np.linalg.norm(V[ref].max(0) - V[ref].min(0)))
    if not diag > 0:
        raise MeshError("original mesh is degenerate (zero bounding box)")
    return Target(P, N, cKDTree(P), diag)


# ----------------------------------------------------------------------------- ICP stages


def _similarity_step(
    Y: np.ndarray, P: np.ndarray, N: np.ndarray, keep: np.ndarray,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """One Gauss–Newton step of point-to-plane similarity ICP on pairs (Y, P) with normals N.

    Returns (log-scale σ, rotation, centre c, translation τ) such that the updated points are
    ``exp(σ) R (Y - c) + c + τ``; the parameters are in units of the point-set radius so the
    7×7 normal equations stay well conditioned at any scale.
    """
    r = np.einsum("ij,ij->i", Y - P, N)
    c = Y[keep].mean(0)
    rad = np.sqrt(((Y[keep] - c) ** 2).sum(1).mean()) or 1.0
    u = (Y[keep] - c) / rad
    nk = N[keep]
    J = np.hstack([np.einsum("ij,ij->i", u, nk)[:, None], np.cross(u, nk), nk])
    x = _solve_normal(J, -r[keep] / rad)
    return float(x[0]), Rotation.from_rotvec(x[1:4]).as_matrix(), c, x[4:7] * rad


def _coarse_icp(
    X: np.ndarray, target: Target, s: float, R: np.ndarray, t: np.ndarray, iters: int,
    s_lo: float, s_hi: float,
) -> tuple[float, np.ndarray, np.ndarray]:
    """Trimmed point-to-plane ICP with scale; keeps the 80 % best pairs, clamps the scale.

    Point-to-plane converges in a handful of steps where point-to-point needs dozens, which
    matters with dozens of hypotheses. The clamp stops a far-off hypothesis from collapsing
    the suspect onto a few target points.
    """
    for _ in range(iters):
        Y = s * X @ R.T + t
        d, j = target.tree.query(Y)
        keep = d <= np.quantile(d, 0.8)
        sig, Ru, c, tau = _similarity_step(Y, target.P[j], target.N[j], keep)
        s_new = min(max(np.exp(sig) * s, s_lo), s_hi)
        es = s_new / s
        s, R, t = s_new, Ru @ R, es * Ru @ (t - c) + c + tau
    return s, R, t


def _two_sided_score(
    X: np.ndarray, Ysamp_tree: cKDTree, O: np.ndarray, target: Target,
    A: np.ndarray, t: np.ndarray,
) -> float:
    """Trimmed mean distances suspect→original (best 90 %) plus original→suspect (best 40 %).

    The second term penalises a hypothesis that fits a shrunken suspect into a small part of the
    original; 40 % survives a crop of up to half of the original.
    """
    d1, _ = target.tree.query(X @ A.T + t)
    d2, _ = Ysamp_tree.query((O - t) @ _inv3(A).T)
    d2 = d2 * np.cbrt(abs(np.linalg.det(A)))  # back to original units
    d1 = np.sort(d1)[: max(1, int(0.9 * len(d1)))]
    d2 = np.sort(d2)[: max(1, int(0.4 * len(d2)))]
    return float(d1.mean() + d2.mean())


def _p2p_similarity(
    X: np.ndarray, target: Target, s: float, R: np.ndarray, t: np.ndarray, iters: int,
) -> tuple[float, np.ndarray, np.ndarray]:
    """Point-to-plane similarity ICP with robust trimming, to convergence.

    Converges quadratically near the solution, so a pure similarity comes back to round-off.
    """
    floor = 1e-12 * target.diag
    prev = np.inf
    for _ in range(iters):
        Y = s * X @ R.T + t
        _, j = target.tree.query(Y)
        r = np.einsum("ij,ij->i", Y - target.P[j], target.N[j])
        keep = np.abs(r) <= _robust_threshold(r, floor)
        rms = float(np.sqrt(np.mean(r[keep] ** 2)))
        if rms > (1.0 - 1e-4) * prev and rms > 1e-9 * target.diag:
            break  # stalled well above round-off: a similarity cannot do better (stretch)
        prev = rms
        sig, Ru, c, tau = _similarity_step(Y, target.P[j], target.N[j], keep)
        es = float(np.exp(sig))
        s, R, t = es * s, Ru @ R, es * Ru @ (t - c) + c + tau
        if abs(sig) < 1e-14 and np.abs(Ru - np.eye(3)).max() < 1e-14 and (
            np.abs(tau).max() < 1e-14 * target.diag
        ):
            break
    return s, R, t


def _affine_rows(
    Y: np.ndarray, P: np.ndarray, N: np.ndarray, c: np.ndarray, rad: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Point-to-plane rows for an affine update ``Y + D (Y - c) + τ`` (D in units of 1/rad).

    Returns (J (k, 12), b (k,)) with unknowns (vec D, τ / rad).
    """
    u = (Y - c) / rad
    J = np.hstack([(N[:, :, None] * u[:, None, :]).reshape(-1, 9), N])
    return J, -np.einsum("ij,ij->i", Y - P, N) / rad


def _apply_affine_update(
    A: np.ndarray, t: np.ndarray, x: np.ndarray, c: np.ndarray, rad: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Compose the map x ↦ A x + t with the update y ↦ y + D (y - c) + τ."""
    D = np.eye(3) + x[:9].reshape(3, 3)
    return D @ A, D @ (t - c) + c + x[9:] * rad


def _affine_icp(
    X: np.ndarray, target: Target, O: np.ndarray | None, A: np.ndarray, t: np.ndarray,
    iters: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Affine ICP: point-to-plane suspect → original rows, optionally with reverse pairs.

    Suspect → original pairs alone let an affine map flatten the suspect onto a strip of the
    original (the residual falls as the suspect collapses). With ``O`` (original points), each
    original point also pulls its nearest mapped suspect point onto itself (point-to-point),
    which forbids the collapse; reverse pairs beyond the forward residual scale are dropped,
    discarding the part of the original a crop removed. Reverse pairs bias the optimum when
    the suspect is sparse, so the caller polishes with ``O=None`` once close.
    """
    floor = 1e-12 * target.diag
    prev = np.inf
    for _ in range(iters):
        Y = X @ A.T + t
        d, j = target.tree.query(Y)
        r = np.einsum("ij,ij->i", Y - target.P[j], target.N[j])
        thr = _robust_threshold(r, floor)
        keep = np.abs(r) <= thr
        c = Y[keep].mean(0)
        rad = float(np.sqrt(((Y[keep] - c) ** 2).sum(1).mean())) or 1.0
        J, b = _affine_rows(Y[keep], target.P[j[keep]], target.N[j[keep]], c, rad)
        if O is not None:
            d2, k = cKDTree(Y).query(O)
            k2 = d2 <= max(thr, float(np.quantile(d, 0.9)))
            # Point-to-point = point-to-plane along each coordinate axis.
            Yk, Ok = Y[k[k2]], O[k2]
            for e in np.eye(3):
                Jr, br = _affine_rows(Yk, Ok, np.broadcast_to(e, Yk.shape), c, rad)
                J, b = np.vstack([J, Jr]), np.concatenate([b, br])
        x = _solve_normal(J, b)
        A, t = _apply_affine_update(A, t, x, c, rad)
        rms = float(np.sqrt(np.mean(r[keep] ** 2)))
        if np.abs(x).max() < 1e-14 or (rms > (1.0 - 1e-4) * prev and rms > 1e-9 * target.diag):
            break  # converged, or stalled well above round-off
        prev = rms
    return A, t


def _residuals(X: np.ndarray, target: Target, A: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(k,) point-to-plane distances of mapped suspect points to the original surface."""
    Y = X @ A.T + t
    _, j = target.tree.query(Y)
    return np.abs(np.einsum("ij,ij->i", Y - target.P[j], target.N[j]))


def rms_inliers(d: np.ndarray, diag: float) -> tuple[float, float]:
    """(rms of the inlier residuals, inlier fraction); threshold as in ``Registration``."""
    keep = d <= _robust_threshold(d, 1e-3 * diag)
    return float(np.sqrt(np.mean(d[keep] ** 2))), float(keep.mean())




def _surface_samples(V: np.ndarray, F: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """(k, 3) points drawn uniformly (by area) on a triangle surface.

    Vertices of a simplified mesh are far from uniform over its surface; area samples are not.
    """
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    f = rng.choice(len(F), size=k, p=area / area.sum())
    r1, r2 = rng.random(k), rng.random(k)
    flip = r1 + r2 > 1
    r1[flip], r2[flip] = 1 - r1[flip], 1 - r2[flip]
    return a[f] + r1[:, None] * (b[f] - a[f]) + r2[:, None] * (c[f] - a[f])


def _coarse_target(target: Target, rng: np.random.Generator, W: np.ndarray | None = None,
                   c: np.ndarray | None = None) -> Target:
    """A random subset of the target points for the hypothesis search, optionally mapped by
    x ↦ W (x - c) (normals by W⁻ᵀ)."""
    sub = rng.permutation(len(target.P))[:_COARSE_TARGET]
    P, N, diag = target.P[sub], target.N[sub], target.diag
    if W is not None:
        P = (P - c) @ W.T
        N = _unit(N @ _inv3(W))
        diag = float(np.linalg.norm(np.ptp(P, axis=0)))
    return Target(P, N, cKDTree(P), diag)


def _initial_alignment(
    Xc: np.ndarray, Vs: np.ndarray, Fs: np.ndarray, Vo: np.ndarray, Fo: np.ndarray,
    coarse: Target, rng: np.random.Generator,
) -> tuple[float, np.ndarray, np.ndarray]:
    """Search moment-frame hypotheses; returns the best similarity (s, R, t) suspect→original.

    Xc: (k, 3) suspect points; coarse: a small original point set (``_coarse_target``).
    """
    cs, Cs, _ = _surface_moments(Vs, Fs)
    co, Co, _ = _surface_moments(Vo, Fo)
    _, Es = np.linalg.eigh(Cs)
    _, Eo = np.linalg.eigh(Co)
    s0 = float(np.sqrt(np.trace(Co) / np.trace(Cs)))
    suspect_tree = cKDTree(_surface_samples(Vs, Fs, _COARSE_TARGET, rng))
    O = coarse.P[: _COARSE_TARGET // 4]

    hyps = []
    for P in _signed_permutations():
        R = Eo @ P @ Es.T
        if np.linalg.det(R) < 0:  # eigh frames may be improper; fix the handedness
            R = Eo @ P @ np.diag([1.0, 1.0, -1.0]) @ Es.T
        for f in _SCALE_FACTORS:
            s = s0 * f
            hyps.append((s, R, co - s * R @ cs))

    # The suspect may not have moved at all (cropping, simplification, remeshing alone):
    # moments are biased by a crop, the identity is not, so it is always a hypothesis.
    hyps.append((1.0, np.eye(3), np.zeros(3)))
    s_lo, s_hi = min(0.4 * s0, 0.9), max(1.6 * s0, 1.1)
    scored = []
    for s, R, t in hyps:
        s, R, t = _coarse_icp(Xc, coarse, s, R, t, 8, s_lo, s_hi)
        scored.append((_two_sided_score(Xc, suspect_tree, O, coarse, s * R, t), s, R, t))
    scored.sort(key=lambda h: h[0])
    refined = []
    for _, s, R, t in scored[:4]:
        s, R, t = _coarse_icp(Xc, coarse, s, R, t, 20, s_lo, s_hi)
        refined.append((_two_sided_score(Xc, suspect_tree, O, coarse, s * R, t), s, R, t))
    _, s, R, t = min(refined, key=lambda h: h[0])
    return s, R, t


def _whitened_alignment(
    X: np.ndarray, Vs: np.ndarray, Fs: np.ndarray, Vo: np.ndarray, Fo: np.ndarray,
    target: Target, rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Affine initial alignment: solid-moment whitening, then the rotation search.

    After whitening, a stretched suspect is a rotated copy of the whitened original, so the
    similarity hypothesis search applies unchanged. Returns (A, t) or None (open surfaces).
    """
    ms = _volume_moments(Vs, Fs, _surface_moments(Vs, Fs)[0])
    mo = _volume_moments(Vo, Fo, _surface_moments(Vo, Fo)[0])
    if ms is None or mo is None:
        return None
    (cs, Cs), (co, Co) = ms, mo
    ls, Es = np.linalg.eigh(Cs)
    lo, Eo = np.linalg.eigh(Co)
    Ws = (Es / np.sqrt(ls)) @ Es.T  # Cs^(-1/2)
    Wo_inv = (Eo * np.sqrt(lo)) @ Eo.T  # Co^(1/2)
    Wo = (Eo / np.sqrt(lo)) @ Eo.T
    Vs_w, Vo_w = (Vs - cs) @ Ws.T, (Vo - co) @ Wo.T
    coarse_w = _coarse_target(target, rng, Wo, co)
    s, Q, t = _initial_alignment((X[:_COARSE_POINTS] - cs) @ Ws.T, Vs_w, Fs, Vo_w, Fo,
                                 coarse_w, rng)
    A = Wo_inv @ (s * Q) @ Ws
    return A, co + Wo_inv @ t - A @ cs


def register_icp(
    Vs: np.ndarray, Fs: np.ndarray, Vo: np.ndarray, Fo: np.ndarray, target: Target,
    allow_affine: bool, rng: np.random.Generator,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray | None, float, float]:
    """Hypothesis search, similarity ICP, optional affine ICP; see the module docstring.

    Every decision is taken on a small point set; only the chosen map is polished on the
    full one. Far-off points make k-d tree queries slow (a stretched suspect is far from the
    original under any similarity), so the large set is only ever queried near the surface.
    Returns (s, R, t, affine or None, rms, inlier fraction).
    """
    ref_s = np.flatnonzero(referenced_mask(Fs, len(Vs)))
    X = Vs[ref_s[rng.permutation(len(ref_s))[:_FINE_POINTS]]]
    Xa = X[:_AFFINE_POINTS]
    s, R, t = _initial_alignment(X[:_COARSE_POINTS], Vs, Fs, Vo, Fo,
                                 _coarse_target(target, rng), rng)
    s, R, t = _p2p_similarity(Xa, target, s, R, t, 50)
    rms, inl = rms_inliers(_residuals(Xa, target, s * R, t), target.diag)

    affine = None
    if allow_affine and rms > _AFFINE_MIN_RMS * target.diag:
        O = target.P[rng.permutation(len(target.P))[:_AFFINE_POINTS]]
        starts = [(s * R, t)]
        # A small stretch is found from the similarity start; only a large one (residual of
        # the order of the stretch, far above noise, smoothing or simplification) needs the
        # whitened search.
        if rms > _STRETCH_RMS * target.diag:
            whitened = _whitened_alignment(X, Vs, Fs, Vo, Fo, target, rng)
            if whitened is not None:
                starts.append(whitened)
        best = None
        for A, ta in starts:
            A, ta = _affine_icp(Xa, target, O, A, ta, 30)
            rms_a, inl_a = rms_inliers(_residuals(Xa, target, A, ta), target.diag)
            if np.linalg.det(A) > 0 and (best is None or rms_a < best[2]):
                best = (A, ta, rms_a, inl_a)
        if (
            best is not None
            and best[2] < _AFFINE_GAIN * rms
            and best[3] >= inl - 0.05
            and _plausible_stretch(best[0], s)
        ):
            affine, t = best[0], best[1]

    if affine is not None:
        affine, t = _affine_icp(X, target, None, affine, t, 20)
        s, R = decompose(affine)
        rms, inl = rms_inliers(_residuals(X, target, affine, t), target.diag)
    else:
        s, R, t = _p2p_similarity(X, target, s, R, t, 50)
        rms, inl = rms_inliers(_residuals(X, target, s * R, t), target.diag)
    return s, R, t, affine, rms, inl


def _plausible_stretch(A: np.ndarray, s: float) -> bool:
    """True when A's singular values stay within a factor _MAX_STRETCH of the similarity scale.

    A residual-lowering affine map far outside that range is a degenerate fit (the suspect
    squashed onto a strip of the original), not a real stretch.
    """
    sv = np.linalg.svd(A, compute_uv=False) / s
    return bool(sv.max() <= _MAX_STRETCH and sv.min() >= 1.0 / _MAX_STRETCH)


def decompose(A: np.ndarray) -> tuple[float, np.ndarray]:
    """Uniform scale |det A|^(1/3) and the closest proper rotation of a 3×3 linear map."""
    U, _, Vt = np.linalg.svd(A)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return float(np.cbrt(abs(np.linalg.det(A)))), U @ D @ Vt
