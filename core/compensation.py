"""Attack compensation (SPEC §3): explain the suspect by the original, keep the rest.

Verification knows the original V, so most of what an attack did to the *host* can be
predicted and removed before the watermark is read:

* smoothing, spectral compression and most geometric filters act on the host as a
  polynomial in the neighbour-averaging operator P = D⁻¹A: the Krylov family
  V, PV, …, P^J V spans their effect;
* a residual pose error (registration is never perfect after simplification or
  cropping) is an affine map v ↦ A v + t;
* a uniform inflation or shrink is a constant offset along the normal.

The watermark of the ``meshmark`` scheme is a displacement along the original vertex
normals, so everything is done on the scalar normal field s = n·(V̂ − V): that is what
normal-ray remeshing measures (tangential motion is projected out), and the effects
above all become linear regressors of s. The watermark, a keyed pseudo-random
combination of band eigenvectors, is nearly orthogonal to those few dozen smooth
regressors and survives the least-squares fit; a second, trimmed fit keeps a few badly
placed vertices (feature edges after simplification) from steering the first.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .mesh import averaging_operator, cotangent_smoothing_operator

# Degree of the host filters. Twelve covers the paper's table 5, whose umbrella smoothing
# runs up to 25 steps (hand_closed): with the source-point reading of
# ``extraction.vertex_readings`` that row reads T 4.3 at depth 8, 7.6 at 12, 7.5 at 16
# (benchmarks/resample_smooth.py; docs/ROBUSTNESS.md). Each step adds 3 regressors.
KRYLOV_DEPTH = 12
# Rows whose residual exceeds this many robust standard deviations are left out of the
# second fit and carry no vote in extraction. For an unattacked copy the residual is the
# watermark itself, nearly Gaussian, so this drops well under 0.1 % of the vertices.
TRIM_SIGMAS = 4.0


def host_filters(V: np.ndarray, F: np.ndarray, depth: int = KRYLOV_DEPTH, *,
                 P: sp.csr_matrix | None = None) -> list[np.ndarray]:
    """The Krylov family of the host: [P^j V − V for j = 1..depth], each (m, 3).

    P: the averaging operator of (V, F) when the caller has it (``MeshInfo.averaging``).
    """
    P = averaging_operator(F, len(V)) if P is None else P
    out = []
    X = V
    for _ in range(depth):
        X = P @ X
        out.append(X - V)
    return out


# Degree of the suspect's own smoothing families (``suspect_filters``; 0 = never read
# with them). Measured with benchmarks/resample_smooth.py (decimate 50 %, then 3 steps
# of MeshLab's cotangent Laplacian, then pose): without them T 0.5–7.8 on 8 of 9
# models, with depth 4 camelhead 19.8, fandisk 12.2, decimated-max 14.8, elephant 16.5,
# rocker-arm 22.8 (``extraction.vertex_readings`` chooses between the two readings).
SUSPECT_DEPTH = 4


def suspect_filters(X: np.ndarray, F: np.ndarray, depth: int | None = None
                    ) -> list[np.ndarray]:
    """Smoothing on the suspect's connectivity, applied to its source points X (n, 3).

    [Q^j X − X for j = 1..depth] for the uniform operator and for the cotangent one
    (``mesh.cotangent_smoothing_operator`` of X): what smoothing the suspect *after* it
    was resampled did to the host, which the original's operators do not span (a
    decimated mesh is smoothed with its own, coarser and adaptive, neighbourhoods).
    depth: None = ``SUSPECT_DEPTH``; 0 = none.
    """
    depth = SUSPECT_DEPTH if depth is None else depth
    out: list[np.ndarray] = []
    if depth <= 0:
        return out
    for Q in (averaging_operator(F, len(X)), cotangent_smoothing_operator(X, F)):
        Y = X
        for _ in range(depth):
            Y = Q @ Y
            out.append(Y - X)
    return out


def field_regressors(V: np.ndarray, direction: np.ndarray, filters: list[np.ndarray]
                     ) -> np.ndarray:
    """(m, 13 + 3·len(filters)) regressors of a field s = d·(V̂ − V) read along ``direction``.

    Columns: d_c·v_d (9, affine pose), d_c (3, translation), 1 (offset along d: an
    inflation when d is the normal), and d_c·(P^j V − V)_c for each host filter, c = x,
    y, z. ``direction``: (m, 3), the unit normals or any per-vertex direction field.
    """
    cols = [direction[:, [c]] * V[:, [d]] for c in range(3) for d in range(3)]
    cols.append(direction)
    cols.append(np.ones((len(V), 1)))
    cols += [direction * X for X in filters]
    return np.hstack(cols)


def remove_band(values: np.ndarray, vertices: list[np.ndarray], bases: list[np.ndarray]
                ) -> np.ndarray:
    """Project every sub-mesh's band out of per-vertex values (m,) or (m, p).

    vertices[p]: global indices of sub-mesh p; bases[p]: its (n_p, r_p) orthonormal band.
    Rows outside every sub-mesh are returned unchanged.
    """
    out = np.array(values, dtype=np.float64, copy=True)
    for verts, B in zip(vertices, bases, strict=True):
        block = out[verts]
        out[verts] = block - B @ (B.T @ block)
    return out


# Below this ratio of out-of-band to total energy of s the suspect is taken as
# unattacked (exact copy, float32 rounding, pure pose change): no fit is made.
CLEAN_RATIO = 1e-3


def is_untouched(s: np.ndarray, rows: np.ndarray, vertices: list[np.ndarray],
                 bases: list[np.ndarray]) -> bool:
    """Does the normal field s (m,) lie in the band, i.e. was only the watermark added?"""
    s_out = remove_band(s, vertices, bases)
    return bool((s_out[rows] ** 2).sum() <= CLEAN_RATIO * (s[rows] ** 2).sum())


def compensated_field(V0: np.ndarray, direction: np.ndarray, V_hat: np.ndarray,
                      rows: np.ndarray, filters: list[np.ndarray], *, untouched: bool
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Residual of the field s = d·(V̂ − V) after the compensation fit.

    V0: original (m, 3); direction: (m, 3) per-vertex reading direction (the original's
    unit normals, or the tangent field of ``meshmark.watermark.tangent_field``); V_hat:
    suspect on the original's vertices (m, 3); rows: (m,) bool, the vertices to use
    (placed by the remeshing and referenced); filters: ``host_filters`` of the original;
    untouched: the suspect is the watermarked mesh itself, only moved (``is_untouched``):
    then no fit is made, since any fit absorbs a little of the watermark — about
    (regressors / band slots) of it, which matters on small meshes with long payloads.
    The fit is made on the whole field (a fit on the out-of-band part alone was measured
    worse after simplification: there the attack's high-frequency error is not shaped
    like its low-frequency one).

    Returns (residual (m,), reliable (m,) bool): vertices whose residual is an outlier
    (beyond ``TRIM_SIGMAS`` robust deviations — a ray that hit the wrong sheet near a
    crop, a collapsed feature) are not reliable and should carry no vote. Rows left out
    are 0 in the residual and not reliable.
    """
    s = np.where(rows, ((V_hat - V0) * direction).sum(axis=1), 0.0)
    if untouched:
        return s, rows.copy()  # nothing attacked: no vertex is an outlier
    r = np.zeros(len(V0))
    X = field_regressors(V0, direction, filters)[rows]
    r[rows], keep, _ = fit_coefficients(s[rows], X)
    inliers = np.zeros(len(V0), dtype=bool)
    inliers[np.flatnonzero(rows)[keep]] = True
    return r, inliers


def fit_coefficients(s: np.ndarray, X: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Residual (n,) of observations s (n,) after the least-squares fit on regressors
    X (n, K), the inliers (n,) bool, and the fitted coefficients (K,) of the columns of
    X: a second fit leaves out the rows beyond ``TRIM_SIGMAS`` robust deviations of the
    first one's residual."""
    scale = np.linalg.norm(X, axis=0)
    scale[scale == 0] = 1.0
    X = X / scale
    coef, *_ = np.linalg.lstsq(X, s, rcond=None)
    r = s - X @ coef
    keep = _inliers(r, np.ones(len(s), dtype=bool))
    if keep.sum() > X.shape[1] and not keep.all():
        coef, *_ = np.linalg.lstsq(X[keep], s[keep], rcond=None)
        r = s - X @ coef
    return r, keep, coef / scale


def fitted_displacement(V: np.ndarray, direction: np.ndarray, filters: list[np.ndarray],
                        coef: np.ndarray) -> np.ndarray:
    """(m, 3) the displacement field whose ``direction`` component a fit explained.

    coef: (13 + 3·len(filters),) coefficients of the ``field_regressors`` columns
    (``fit_coefficients``) — the affine map, the translation, the offset along
    ``direction`` and each filter's weight per axis — read back as a vector field on the
    original's vertices V (m, 3): D = A V + t + β d + Σ_j diag(γ_j) (P^j V − V).
    """
    D = V @ coef[:9].reshape(3, 3).T + coef[9:12] + coef[12] * direction
    for j, X in enumerate(filters):
        D = D + X * coef[13 + 3 * j: 16 + 3 * j]
    return D


def _inliers(r: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """rows whose |r| is within ``TRIM_SIGMAS`` robust standard deviations (MAD)."""
    med = np.median(r[rows])
    mad = 1.4826 * np.median(np.abs(r[rows] - med))
    if mad <= 0:
        return rows.copy()
    return rows & (np.abs(r - med) <= TRIM_SIGMAS * mad)
