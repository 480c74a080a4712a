"""The detector: the calibrated false-alarm verdict, and the paper's bit correlation.

SPEC §3 "The verdict" (the default): a soft, chip-level statistic T of the slot readings
against the key's ±1 signs, and ``false_alarm_bound`` — a bound on P(T ≥ t) that holds by
construction under the null (suspect not marked with this key: the smaller of Hoeffding's
and Bentkus–Dzindzalieta's bounds for Rademacher sums); present ⇔ bound ≤
``max_false_positive`` (``DEFAULT_MAX_FALSE_POSITIVE``).

SPEC §2 (the paper's protocol, kept for the paper's tables): present when corr(Ŵ, W) ≥
threshold (0.8 by default); where either vector is constant the correlation is undefined
and counts as 0. Beside the verdict it reports the bit errors, the detector response
(correlation with 499 other random watermarks, as in the paper's figures) and the exact
probability that a random k-bit watermark reaches the observed correlation (binomial law).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .defaults import DEFAULT_THRESHOLD, RESPONSE_COUNT
from .keyed import keyed_signs
from .params import check_threshold


def correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation of two equal-length vectors; 0.0 where either is constant."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if np.all(np.abs(a) == 1) and np.all(np.abs(b) == 1):
        # ±1 vectors: integer sums, so a perfect match gives exactly 1.0 (not 0.999…)
        k, sa, sb, sab = len(a), a.sum(), b.sum(), a @ b
        den = (k * k - sa * sa) * (k * k - sb * sb)
        return 0.0 if den <= 0 else float((k * sab - sa * sb) / np.sqrt(den))
    da, db = a - a.mean(), b - b.mean()
    na, nb = np.sqrt(da @ da), np.sqrt(db @ db)
    if na <= 1e-12 * max(1.0, np.abs(a).max()) or nb <= 1e-12 * max(1.0, np.abs(b).max()):
        return 0.0
    return float(np.clip((da @ db) / (na * nb), -1.0, 1.0))


def false_positive_probability(extracted: np.ndarray, observed: float) -> float:
    """P(corr(Ŵ, W') ≥ observed) for W' uniform on {−1, +1}^k, Ŵ = ``extracted`` fixed.

    Exact: with p = #(+1) in Ŵ, let u ~ Bin(p, ½) be the +1s of W' where Ŵ = +1 and
    v ~ Bin(k−p, ½) those where Ŵ = −1; corr is a function of (u, v), so the probability
    is a finite sum over the (p+1)(k−p+1) outcomes. A constant Ŵ has corr 0 with every W'.
    """
    x = np.where(np.asarray(extracted) > 0, 1.0, -1.0)
    k = len(x)
    p = int((x > 0).sum())
    u = np.arange(p + 1)[:, None]
    v = np.arange(k - p + 1)[None, :]
    # ±1 vectors: Σxy = 2(u − (k−p−v)) − (u + (k−p−v)) ... written through agreements:
    agree = u + (k - p - v)  # positions where W' equals Ŵ
    sxy = 2.0 * agree - k
    sx, sy = 2.0 * p - k, 2.0 * (u + v) - k
    num = k * sxy - sx * sy
    den = np.sqrt((k * k - sx * sx) * (k * k - sy * sy))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)
    # imported here: scipy.stats costs about 1.5 s to import, which every command
    # (``meshmark --version`` included) would otherwise pay when meshmark is imported
    from scipy.stats import binom

    prob = binom.pmf(u, p, 0.5) * binom.pmf(v, k - p, 0.5)
    return float(np.clip(prob[corr >= observed - 1e-9].sum(), 0.0, 1.0))


def detector_response(extracted: np.ndarray, seed: int, count: int = RESPONSE_COUNT) -> np.ndarray:
    """(count,) correlations of Ŵ with ``count`` random watermarks (keyed, reproducible)."""
    k = len(extracted)
    W = keyed_signs(seed, "detector-response", count * k).reshape(count, k).astype(np.float64)
    x = np.asarray(extracted, dtype=np.float64)
    dx = x - x.mean()
    dW = W - W.mean(axis=1, keepdims=True)
    nx = np.sqrt(dx @ dx)
    nW = np.sqrt((dW * dW).sum(axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.where((nW > 0) & (nx > 0), dW @ dx / (nW * nx), 0.0)
    return r


@dataclass
class Detection:
    """Verdict of the detector on one extracted bit vector."""

    present: bool
    correlation: float
    threshold: float
    bit_errors: int
    false_positive_probability: float
    extracted: np.ndarray
    responses: np.ndarray


def detect(extracted: np.ndarray, watermark: np.ndarray, *, threshold: float = DEFAULT_THRESHOLD,
           seed: int = 0) -> Detection:
    """Compare extracted ±1 bits (k,) with the key's watermark (k,).

    ``threshold`` must be in (0, 1] (ParameterError otherwise): a threshold <= 0 would
    call an unmarked mesh present, NaN would make every verdict absent.
    """
    threshold = check_threshold(threshold)
    extracted = np.where(np.asarray(extracted) > 0, 1, -1).astype(np.int8)
    corr = correlation(extracted, watermark)
    return Detection(
        present=bool(corr >= threshold),
        correlation=corr,
        threshold=float(threshold),
        bit_errors=int((extracted != np.asarray(watermark)).sum()),
        false_positive_probability=false_positive_probability(extracted, corr),
        extracted=extracted,
        responses=detector_response(extracted, seed),
    )


# --------------------------------------------------------------------- calibrated verdict


def chip_statistic(signs: np.ndarray, amplitudes: np.ndarray) -> float:
    """T = Σ_u c_u a_u / sqrt(Σ_u a_u²) over the key's independent sign units u.

    signs: (n,) ±1, the key's sign of each unit (a slot's chip × its bit, or a bit where
    a scheme has no chips). amplitudes: (n,) float, the unit's reading a_u (any units:
    T is scale-invariant). T = 0 when every amplitude is 0 (nothing was read).
    Under the null the signs are i.i.d. Rademacher independent of a, so T ≤ sqrt(n) and
    ``false_alarm_bound`` applies.
    """
    c = np.asarray(signs, dtype=np.float64)
    a = np.asarray(amplitudes, dtype=np.float64)
    a = np.where(np.isfinite(a), a, 0.0)
    top = float(np.abs(a).max()) if len(a) else 0.0
    if top <= 0.0:
        return 0.0
    a = a / top  # sums of squares of tiny or huge readings neither underflow nor overflow
    return float((c @ a) / np.sqrt(a @ a))


_LN10 = math.log(10.0)
#: Bentkus & Dzindzalieta, "A tight Gaussian bound for weighted sums of Rademacher random
#: variables", Bernoulli 21(2):1231–1237, 2015: P(Σ a_u c_u ≥ x) ≤ c* P(η ≥ x) for every
#: x when Σ a_u² ≤ 1, η ~ N(0, 1); c* = 1 / (4 P(η ≥ √2)) ≈ 3.1787 is the smallest such
#: constant.
GAUSSIAN_TAIL_FACTOR = 1.0 / (2.0 * math.erfc(1.0))
#: Above this t, P(η ≥ t) is bounded by φ(t)/t (Mills' ratio) instead of erfc, which
#: underflows near t = 38.
_MILLS_FROM = 30.0


def _log_gaussian_tail_bound(t: float) -> float:
    """An upper bound on ln P(η ≥ t), η ~ N(0, 1), t > 0 (accurate to rounding below 30)."""
    if t < _MILLS_FROM:
        return math.log(0.5 * math.erfc(t / math.sqrt(2.0)))
    return -0.5 * t * t - math.log(t * math.sqrt(2.0 * math.pi))


def false_alarm_bound(statistic: float) -> tuple[float, float]:
    """(P, log10 P): a bound on P(T ≥ t) under the null for t > 0, else 1.

    T = Σ c_u a_u / ‖a‖ with c i.i.d. Rademacher independent of the amplitudes a. Two
    bounds hold exactly for any fixed a, and the smaller is taken: Hoeffding's
    exp(−t²/2) (Σ c a is sub-Gaussian with variance proxy Σ a²), and Bentkus and
    Dzindzalieta's c* P(η ≥ t), c* = :data:`GAUSSIAN_TAIL_FACTOR` ≈ 3.178, smaller for
    t > 0.67 (4.1–4.3 times smaller near T = 5: the default limit 1e-6 asks T ≥ 4.98
    instead of 5.26, with the same guarantee). Computed in log space: log10 P stays
    finite where P itself underflows (t > 38).
    """
    t = float(statistic)
    if not (t > 0.0) or not math.isfinite(t):
        # t ≤ 0 (or no reading at all) is no evidence; +inf cannot come out of
        # chip_statistic, whose |T| ≤ sqrt(n)
        return 1.0, 0.0
    log_p = min(-0.5 * t * t, math.log(GAUSSIAN_TAIL_FACTOR) + _log_gaussian_tail_bound(t))
    return math.exp(log_p), log_p / _LN10


def statistic_needed(max_false_positive: float) -> float:
    """The smallest t whose :func:`false_alarm_bound` is ≤ ``max_false_positive`` (0 < p < 1)."""
    lo, hi = 0.0, 40.0
    for _ in range(100):  # bisection: the bound falls monotonically in t
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if false_alarm_bound(mid)[0] <= max_false_positive else (mid, hi)
    return hi


def decision_rule(max_false_positive: float | None, threshold: float | None) -> str:
    """The rule a verdict was made by, as shown to the user and written in the JSON."""
    if threshold is not None:
        return f"correlation ≥ {float(threshold):g}"
    return f"false-alarm ≤ {float(max_false_positive):g}"
