"""Surface distances between two meshes through pymeshlab's Hausdorff filter, and the
strength search that holds a watermark's distortion to an MRMS budget.

Definitions (Wang, Lavoué, Denis, Baskurt, "A benchmark for 3D mesh watermarking",
SMI 2010, which computes them with Metro):

* d_rms(a → b) = sqrt( (1/|a|) ∫_{p ∈ a} d(p, b)² dp ), d(p, b) the distance from p to
  the closest point of the surface b;
* **MRMS(a, b) = max(d_rms(a → b), d_rms(b → a))** — the *maximum* of the two one-sided
  RMS distances (the benchmark's "maximum root mean square error");
* Hausdorff(a, b) = max(max_p d(p, b), max_q d(q, a)).

Both are returned in **percent of the bounding-box diagonal of mesh a** (the original),
computed over a's referenced vertices.

Sampling. pymeshlab's own face sampling (``sampleface=True``) is Monte-Carlo with an
unseeded generator: two calls on the same meshes differ by ~0.3 % on cow, which would make
a strength search non-monotonic. So the sample points are generated here, deterministic
and area-uniform — systematic sampling of the cumulative triangle area (N equally spaced
positions, each triangle receiving ≈ N·area/|a| samples), positions within a triangle from
the offset inside its area interval and a golden-ratio sequence, mapped with the
square-root rule — and handed to ``get_hausdorff_distance`` as a point cloud with vertex
sampling of *all* its points (``samplevert=True, samplenum=N``), against the other
mesh's triangles. N = clip(3 × #triangles, 30,000, 2,000,000). The point-to-surface
distances are computed by MeshLab in double precision (identical meshes give ~1e-16).
``maxdist`` is set beyond any possible distance so no sample is discarded.
The Hausdorff distance uses the same samples plus all referenced vertices of the
sampled mesh (maxima are often attained at vertices).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pymeshlab

from meshmark.budget import search_strength

__all__ = ["mrms", "hausdorff", "one_sided_distance", "surface_samples", "strength_for_budget"]

MIN_SAMPLES = 30_000
MAX_SAMPLES = 2_000_000
SAMPLES_PER_FACE = 3
_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


def _arrays(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int32)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise ValueError("need V (m, 3) and a non-empty F (t, 3)")
    if not np.all(np.isfinite(V)):
        raise ValueError("V has non-finite coordinates")
    return V, F


def _bbox_diagonal(V: np.ndarray, F: np.ndarray) -> float:
    U = V[np.unique(F)]
    return float(np.linalg.norm(U.max(axis=0) - U.min(axis=0)))


def surface_samples(V: np.ndarray, F: np.ndarray, n: int | None = None) -> np.ndarray:
    """Deterministic area-uniform points on the surface (V, F).

    Args:
        V: (m, 3) vertices; F: (t, 3) triangles.
        n: number of samples; default clip(3·t, 30,000, 2,000,000).

    Returns:
        (n, 3) float64 points (systematic sampling of the cumulative area, see module doc).
    """
    V, F = _arrays(V, F)
    if n is None:
        n = int(np.clip(SAMPLES_PER_FACE * len(F), MIN_SAMPLES, MAX_SAMPLES))
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(B - A, C - A), axis=1)
    cdf = np.cumsum(area)
    total = cdf[-1]
    if not total > 0:
        raise ValueError("the mesh has zero surface area")
    q = (np.arange(n) + 0.5) * (total / n)
    tri = np.minimum(np.searchsorted(cdf, q, side="right"), len(F) - 1)
    start = cdf[tri] - area[tri]
    with np.errstate(divide="ignore", invalid="ignore"):
        u1 = np.where(area[tri] > 0, (q - start) / area[tri], 0.5)
    u1 = np.clip(u1, 0.0, 1.0)
    u2 = (np.arange(n) * _GOLDEN) % 1.0
    s = np.sqrt(u1)
    b0, b1, b2 = 1.0 - s, s * (1.0 - u2), s * u2
    return b0[:, None] * A[tri] + b1[:, None] * B[tri] + b2[:, None] * C[tri]


def _distance_stats(P: np.ndarray, V_b: np.ndarray, F_b: np.ndarray) -> dict:
    """pymeshlab Hausdorff filter from the points P to the surface (V_b, F_b)."""
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.ascontiguousarray(P)))
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V_b, face_matrix=F_b))
    span = np.vstack([P.min(axis=0), P.max(axis=0), V_b.min(axis=0), V_b.max(axis=0)])
    far = 10.0 * float(np.linalg.norm(span.max(axis=0) - span.min(axis=0))) + 1.0
    res = ms.get_hausdorff_distance(
        sampledmesh=0,
        targetmesh=1,
        savesample=False,
        samplevert=True,
        sampleedge=False,
        samplefauxedge=False,
        sampleface=False,
        samplenum=len(P),
        maxdist=pymeshlab.PureValue(far),
    )
    if int(res["n_samples"]) != len(P):
        raise RuntimeError(
            f"Hausdorff filter used {res['n_samples']} of {len(P)} samples"
        )
    return res


def one_sided_distance(
    V_a: np.ndarray, F_a: np.ndarray, V_b: np.ndarray, F_b: np.ndarray
) -> tuple[float, float]:
    """(RMS, max) of the distance from the surface a to the surface b, in model units.

    RMS over the area-uniform samples of a; max over those samples and a's referenced
    vertices.
    """
    V_a, F_a = _arrays(V_a, F_a)
    V_b, F_b = _arrays(V_b, F_b)
    P = surface_samples(V_a, F_a)
    rms = float(_distance_stats(P, V_b, F_b)["RMS"])
    W = np.vstack([P, V_a[np.unique(F_a)]])
    mx = float(_distance_stats(W, V_b, F_b)["max"])
    return rms, mx


def _rms(V_a, F_a, V_b, F_b) -> float:
    return float(_distance_stats(surface_samples(V_a, F_a), V_b, F_b)["RMS"])


def mrms(V_a: np.ndarray, F_a: np.ndarray, V_b: np.ndarray, F_b: np.ndarray) -> float:
    """MRMS = max(d_rms(a → b), d_rms(b → a)), in % of the bbox diagonal of mesh a.

    Args:
        V_a, F_a: mesh a (the original), (m_a, 3) float, (t_a, 3) int.
        V_b, F_b: mesh b (e.g. the watermarked one); any connectivity.

    Returns:
        MRMS in percent (0.012 means 0.012 % of a's diagonal).
    """
    V_a, F_a = _arrays(V_a, F_a)
    V_b, F_b = _arrays(V_b, F_b)
    diag = _bbox_diagonal(V_a, F_a)
    if not diag > 0:
        raise ValueError("mesh a has a degenerate bounding box")
    return 100.0 * max(_rms(V_a, F_a, V_b, F_b), _rms(V_b, F_b, V_a, F_a)) / diag


def hausdorff(V_a: np.ndarray, F_a: np.ndarray, V_b: np.ndarray, F_b: np.ndarray) -> float:
    """Symmetric Hausdorff distance in % of the bbox diagonal of mesh a (sampled: the
    area-uniform samples plus all vertices of each side)."""
    V_a, F_a = _arrays(V_a, F_a)
    V_b, F_b = _arrays(V_b, F_b)
    diag = _bbox_diagonal(V_a, F_a)
    if not diag > 0:
        raise ValueError("mesh a has a degenerate bounding box")
    _, ab = one_sided_distance(V_a, F_a, V_b, F_b)
    _, ba = one_sided_distance(V_b, F_b, V_a, F_a)
    return 100.0 * max(ab, ba) / diag


def strength_for_budget(
    make_watermarked: Callable[[float], np.ndarray],
    V: np.ndarray,
    F: np.ndarray,
    max_mrms: float,
    *,
    lo: float = 0.0,
    hi: float,
    tol: float = 0.02,
    max_evals: int = 12,
) -> tuple[float, float]:
    """Largest strength s in [lo, hi] whose watermarked mesh stays within an MRMS budget.

    ``make_watermarked(s)`` returns the (m, 3) watermarked vertices for strength s, with
    the connectivity F of the original V. The displacement is linear in s, so MRMS(s) is
    close to linear and MRMS(0) = 0: the search probes ``hi``, then takes secant steps
    aimed at (1 − tol/2)·max_mrms (``meshmark.budget.search_strength``, the search every
    front end's budget shares). A linear response takes 2–3 evaluations.

    Args:
        make_watermarked: strength → (m, 3) vertices.
        V: (m, 3) original vertices; F: (t, 3) triangles.
        max_mrms: budget, in % of the bbox diagonal (as :func:`mrms`).
        lo, hi: search range, 0 ≤ lo < hi.
        tol: relative tolerance; the search stops once
            (1 − tol)·max_mrms ≤ MRMS(s) ≤ max_mrms.
        max_evals: cap on MRMS evaluations (each costs a Hausdorff filter run pair).

    Returns:
        (s, achieved MRMS). The achieved value never exceeds max_mrms: only evaluated,
        feasible strengths are returned. If hi itself is within budget, (hi, MRMS(hi));
        if the cap is reached first, the best feasible strength found.

    Raises:
        ValueError: bad arguments, or MRMS(lo) already exceeds the budget.
    """
    V, F = _arrays(V, F)

    def f(s: float) -> float:
        return mrms(V, F, np.asarray(make_watermarked(s), dtype=np.float64), F)

    return search_strength(f, max_mrms, lo=lo, hi=hi, tol=tol, max_evals=max_evals)
