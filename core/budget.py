"""The strength search behind every distortion budget (``embed --max-mrms``, the pymeshlab
filters' and Blender's ``max_mrms``): the largest strength whose measured distortion stays
within a limit.

The measure is the front end's (pymeshlab's Hausdorff filter on the MeshLab side,
``meshmark.report.distortion.mrms_percent`` — numpy/scipy — in Blender); the search is
written once, here. numpy only.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["search_strength"]


def search_strength(measure: Callable[[float], float], limit: float, *, lo: float = 0.0,
                    hi: float, tol: float = 0.02, max_evals: int = 12,
                    name: str = "MRMS") -> tuple[float, float]:
    """Largest strength s in [lo, hi] whose ``measure(s)`` stays within ``limit``.

    The displacement is linear in s, so a distance measure is close to linear with
    measure(0) = 0: the search probes ``hi``, then takes secant steps aimed at
    (1 − tol/2)·limit — through the origin first, then in log-log space between the
    bracketing evaluations (exact when measure ∝ s^p) — falling back to bisection when a
    step leaves the bracket or the same side is hit twice running. A linear response
    takes 2–3 evaluations.

    Args:
        measure: strength → distortion (same unit as ``limit``, e.g. MRMS in %).
        limit: the budget, > 0.
        lo, hi: search range, 0 ≤ lo < hi.
        tol: relative tolerance; the search stops once (1 − tol)·limit ≤ measure(s) ≤ limit.
        max_evals: cap on evaluations of ``measure``.
        name: what is measured, for the error message.

    Returns:
        (s, measure(s)). The value never exceeds ``limit``: only evaluated, feasible
        strengths are returned. If hi itself is within budget, (hi, measure(hi)); if the
        cap is reached first, the best feasible strength found.

    Raises:
        ValueError: bad arguments, or measure(lo) already exceeds the budget.
    """
    if not (limit > 0 and 0 < tol < 1 and 0 <= lo < hi):
        raise ValueError("need a budget > 0, 0 < tol < 1 and 0 <= lo < hi")
    f = measure
    target = (1.0 - 0.5 * tol) * limit
    accept_lo = (1.0 - tol) * limit

    def too_high(val: float) -> ValueError:
        return ValueError(f"{name} at the lowest strength {lo} is {val:.6g} %, above the "
                          f"budget {limit:.6g} %")

    n_eval = 1
    f_hi = f(hi)
    if f_hi <= limit:
        return float(hi), f_hi
    # feasible side of the bracket; measure(0) = 0 for a displacement linear in s
    s_lo, f_lo = (0.0, 0.0) if lo == 0 else (lo, None)
    s_hi = hi
    best: tuple[float, float] | None = (0.0, 0.0) if lo == 0 else None
    last_side, stuck = "", False
    while n_eval < max_evals:
        width = s_hi - s_lo
        if f_lo is None or f_lo <= 0:
            guess = s_hi * target / f_hi  # secant through the origin
        else:
            # secant in log-log space: exact for measure ∝ s^p, so for the linear case too
            p = np.log(f_hi / f_lo) / np.log(s_hi / s_lo)
            guess = s_lo * (target / f_lo) ** (1.0 / p) if p > 0 else 0.5 * (s_lo + s_hi)
        if f_lo is None and guess <= lo:
            guess = lo  # the budget is probably below measure(lo): check lo itself
        elif stuck or not (s_lo + 1e-3 * width < guess < s_hi - 1e-3 * width):
            # bisection when the step leaves the bracket or one side stagnates
            guess = np.sqrt(s_lo * s_hi) if s_lo > 0 else 0.5 * (s_lo + s_hi)
        guess = float(guess)
        val = f(guess)
        n_eval += 1
        side = "lo" if val <= limit else "hi"
        stuck = side == last_side
        last_side = side
        if side == "lo":
            if best is None or guess > best[0]:
                best = (guess, val)
            if val >= accept_lo:
                return guess, val
            s_lo, f_lo = guess, val
        else:
            if guess <= lo:
                raise too_high(val)
            s_hi, f_hi = guess, val
    if best is None:
        val = f(lo)
        if val > limit:
            raise too_high(val)
        best = (float(lo), val)
    return best
