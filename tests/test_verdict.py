"""The calibrated verdict (issue 11, SPEC §3 "The verdict"): statistic, bound, rule, JSON."""

from __future__ import annotations

import json
import math
from itertools import product

import numpy as np
import pytest

import meshmark
from meshmark import MeshmarkError
from meshmark.defaults import DEFAULT_MAX_FALSE_POSITIVE
from meshmark.detector import (
    GAUSSIAN_TAIL_FACTOR,
    chip_statistic,
    decision_rule,
    false_alarm_bound,
    statistic_needed,
)
from meshmark.evaluation.attacks import noise, quantization, smoothing
from meshmark.extraction import sign_units, slot_amplitudes, slot_readings
from meshmark.keyed import keyed_signs
from meshmark.schemes import get_scheme, slot_layout
from meshmark.verification import align_suspect
from meshmark.watermark import spectral_frame

from .conftest import grid_mesh

NEW_FIELDS = ("statistic", "false_alarm_probability", "log10_false_alarm", "decision_rule",
              "message_crc_ok", "max_false_positive", "sign_units")
KEPT_FIELDS = ("present", "correlation", "threshold", "bits", "bit_errors",
               "false_positive_probability", "message", "response_max", "response_count")


# ------------------------------------------------------------------ the bound itself


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8, 12])
def test_bound_is_above_the_exact_tail_for_any_readings(n):
    """For fixed amplitudes a, P(T ≥ t) over all 2^n sign vectors ≤ the bound (n = 2 with
    equal amplitudes is Bentkus–Dzindzalieta's extreme case: P(T ≥ √2) = 1/4 = c* P(η ≥ √2))."""
    rng = np.random.default_rng(n)
    signs = np.array(list(product([-1.0, 1.0], repeat=n)))
    for trial in range(6):
        a = {0: np.ones(n), 1: rng.standard_normal(n), 2: rng.exponential(size=n) ** 3,
             3: np.r_[1e3, np.ones(n - 1) * 1e-3], 4: np.r_[np.zeros(n - 1), 1.0],
             5: rng.standard_cauchy(n)}[trial][:n]
        T = np.array([chip_statistic(c, a) for c in signs])
        for t in np.unique(T):
            exact = float((T >= t - 1e-12).mean())
            assert exact <= false_alarm_bound(t)[0] + 1e-12, (n, trial, t)


def test_bound_is_computed_in_log_space_and_is_one_without_evidence():
    p, lg = false_alarm_bound(50.0)
    assert p == 0.0  # the bound, below exp(−1250), truly underflows …
    mills = math.log(GAUSSIAN_TAIL_FACTOR) - 1250.0 - math.log(50.0 * math.sqrt(2 * math.pi))
    assert lg == pytest.approx(mills / math.log(10.0))  # … its logarithm does not
    p, lg = false_alarm_bound(10.0)
    gauss = 0.5 * math.erfc(10.0 / math.sqrt(2.0))
    assert p == pytest.approx(GAUSSIAN_TAIL_FACTOR * gauss) and lg == pytest.approx(
        math.log10(GAUSSIAN_TAIL_FACTOR * gauss))
    assert false_alarm_bound(0.0) == (1.0, 0.0)
    assert false_alarm_bound(-3.0) == (1.0, 0.0)


def test_bound_is_the_smaller_of_hoeffding_and_the_gaussian_tail_and_falls_with_t():
    assert GAUSSIAN_TAIL_FACTOR == pytest.approx(3.1787, abs=1e-4)  # the paper: ≈ 3.178
    assert false_alarm_bound(0.5)[0] == pytest.approx(math.exp(-0.125))  # Hoeffding's
    t = np.linspace(0.01, 60.0, 6001)
    lg = np.array([false_alarm_bound(x)[1] for x in t])
    assert np.all(lg <= -0.5 * t * t / math.log(10.0) + 1e-12)
    assert np.all(np.diff(lg) < 0)  # also across the switch to Mills' ratio at 30
    # the default limit 1e-6 needs T ≥ 4.98 (Hoeffding alone: 5.26)
    need = statistic_needed(1e-6)
    assert need == pytest.approx(4.982, abs=1e-3)
    assert false_alarm_bound(need)[0] <= 1e-6 < false_alarm_bound(need - 1e-3)[0]


def test_statistic_is_scale_invariant_and_zero_without_readings():
    c = np.array([1.0, -1.0, 1.0, 1.0])
    a = np.array([0.5, -0.2, 0.1, 2.0])
    assert chip_statistic(c, a) == pytest.approx(chip_statistic(c, 1e-200 * a))
    assert chip_statistic(c, a) == pytest.approx(chip_statistic(c, 1e200 * a))
    assert chip_statistic(c, np.zeros(4)) == 0.0
    assert chip_statistic(c, c) == pytest.approx(2.0)  # perfect match: sqrt(n)


def test_decision_rule_text():
    assert decision_rule(1e-6, None) == "false-alarm ≤ 1e-06"
    assert decision_rule(1e-6, 0.8) == "correlation ≥ 0.8"


# ------------------------------------------------------------------ calibration


def _random_key_log10(sch, key, frame, readings, count: int, base: int) -> np.ndarray:
    sizes = [b.B.shape[1] for b in frame.bases]
    amps = slot_amplitudes(readings)
    out = np.empty(count)
    for i in range(count):
        layout = slot_layout(sch, sizes, key.bits, base + i)
        W = keyed_signs(base + i, "watermark", key.bits)
        out[i] = false_alarm_bound(chip_statistic(*sign_units(sch, layout, W, amps)))[1]
    return out


def test_calibration_on_2000_negative_reads_of_a_small_mesh():
    """Random keys over fixed readings (unmarked, attacked, other-key marked copies)."""
    V, F = grid_mesh(30, seed=3)
    V_a, key = meshmark.embed(V, F, seed=1, patch_size=200)
    V_b, _ = meshmark.embed(V, F, seed=2, patch_size=200)
    sch = get_scheme(key.scheme)
    frame = spectral_frame(V, F, key.labels, sch, key.band)
    suspects = [noise(V, F, 0.3, 0), quantization(V, F, 8, 0), smoothing(V_a, F, 10, 0),
                noise(V_b, F, 0.1, 1)]
    lg = []
    for i, (Vs, Fs) in enumerate(suspects):
        V_hat, missing, _, resampled = align_suspect(V, F, V_suspect=Vs, F_suspect=Fs)
        rd = slot_readings(sch, key, V, F, V_hat, missing, frame,
                           tangential=resampled is None, resampled=resampled)
        lg.append(_random_key_log10(sch, key, frame, rd, 500, 10_000 + 1000 * i))
    lg = np.concatenate(lg)
    n = len(lg)
    assert n == 2000
    for p in (1e-1, 1e-2, 1e-3):
        frac = float((lg <= math.log10(p)).mean())
        assert frac <= p + 3.0 * math.sqrt(p * (1 - p) / n), (p, frac)
    assert int((lg <= math.log10(1e-6)).sum()) == 0


# ------------------------------------------------------------------ verify


@pytest.fixture(scope="module")
def grid_marked():
    V, F = grid_mesh(30, seed=3)
    # 32 bits at band 0.1 explicitly: the capacity-aware defaults would widen the band
    V_w, key = meshmark.embed(V, F, seed=4, patch_size=200, bits=32, band=0.1)
    return V, F, V_w, key


def test_marked_copy_is_present_with_a_tiny_false_alarm_and_original_absent(grid_marked):
    V, F, V_w, key = grid_marked
    Vs, Fs = noise(V_w, F, 0.3, 0)
    r = meshmark.verify(V, F, Vs, Fs, key)
    assert r.present and r.false_alarm_probability < 1e-10
    assert r.decision_rule == "false-alarm ≤ 1e-06"
    assert r.max_false_positive == DEFAULT_MAX_FALSE_POSITIVE
    # same connectivity: both channels read, combined per slot (one sign unit per slot)
    assert r.sign_units == sum(b.B.shape[1] for b in spectral_frame(
        V, F, key.labels, get_scheme(key.scheme), key.band).bases)
    assert r.statistic <= math.sqrt(r.sign_units) + 1e-9
    o = meshmark.verify(V, F, V, F, key)
    assert not o.present and o.false_alarm_probability == 1.0 and o.statistic == 0.0


def test_explicit_threshold_keeps_the_paper_rule(grid_marked):
    V, F, V_w, key = grid_marked
    # a noisy copy with 2 bit errors of 32 (correlation 0.87): present by its false-alarm
    # probability, absent by the paper's rule at threshold 1 (thresholds above 1 are
    # refused since issue 12)
    Vs, Fs = noise(V_w, F, 0.3, 0)
    calibrated = meshmark.verify(V, F, Vs, Fs, key)
    paper = meshmark.verify(V, F, Vs, Fs, key, threshold=1.0)
    assert calibrated.present and not paper.present
    assert paper.decision_rule == "correlation ≥ 1" and paper.threshold == 1.0
    assert paper.statistic == calibrated.statistic  # the statistic is still reported
    assert meshmark.verify(V, F, Vs, Fs, key, threshold=0.8).present


@pytest.mark.parametrize("bad", [0, 1, 1.5, -1e-6, float("nan"), float("inf"), "x", None])
def test_max_false_positive_outside_the_open_unit_interval_is_refused(grid_marked, bad):
    V, F, V_w, key = grid_marked
    with pytest.raises(MeshmarkError, match=r"\(0, 1\)"):
        meshmark.verify(V, F, V_w, F, key, max_false_positive=bad)


def test_a_stricter_limit_can_turn_the_verdict(grid_marked):
    V, F, V_w, key = grid_marked
    Vs, Fs = noise(V_w, F, 0.3, 0)
    r = meshmark.verify(V, F, Vs, Fs, key)
    limit = 0.5 * r.false_alarm_probability
    assert not meshmark.verify(V, F, Vs, Fs, key, max_false_positive=limit).present


def test_json_fields_are_present_and_serialisable_without_nan(grid_marked):
    V, F, V_w, key = grid_marked
    for Vs in (V_w, V, noise(V_w, F, 0.5, 2)[0]):
        d = meshmark.verify(V, F, Vs, F, key).to_dict()
        for name in NEW_FIELDS + KEPT_FIELDS:
            assert name in d, name
        assert d["message_crc_ok"] is None  # no message in this key
        assert isinstance(d["log10_false_alarm"], float)
        json.dumps(d, allow_nan=False)


def test_paper_scheme_signs_are_its_bits_and_a_message_falls_back_to_correlation(grid_marked):
    V, F, _, _ = grid_marked
    V_w, key = meshmark.embed(V, F, seed=5, patch_size=200, scheme="paper", bits=32)
    r = meshmark.verify(V, F, V_w, F, key)
    # no chips: the slots of a bit share its sign, so the Rademacher units are the bits
    assert r.sign_units == 32 and r.present and r.statistic <= math.sqrt(32) + 1e-9
    V_m, key_m = meshmark.embed(V, F, seed=5, patch_size=200, scheme="paper", message="AB")
    rm = meshmark.verify(V, F, V_m, F, key_m)
    # a code word in a chipless scheme: nothing is random, so no bound is claimed
    assert rm.false_alarm_probability == 1.0 and rm.decision_rule.startswith("correlation")
    assert rm.present == (rm.correlation >= 0.8) and rm.message_crc_ok is True


def test_message_copy_after_meshlab_laplacian_is_present_by_the_calibrated_rule(cow):
    """The issue's case: 188 coded bits on the cow, 5 steps of MeshLab's Laplacian."""
    pymeshlab = pytest.importorskip("pymeshlab")
    V, F = cow
    V_w, key = meshmark.embed(V, F, seed=1, message="ACME 2026")
    assert key.bits == 188
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V_w, face_matrix=F.astype(np.int32)))
    ms.apply_filter("apply_coord_laplacian_smoothing", stepsmoothnum=5)
    m = ms.current_mesh()
    Vs, Fs = m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)
    r = meshmark.verify(V, F, Vs, Fs, key)
    assert r.present and r.log10_false_alarm < -20
    paper = meshmark.verify(V, F, Vs, Fs, key, threshold=0.8)
    assert paper.present == (paper.correlation >= 0.8)
    assert r.message_crc_ok is (r.message is not None)
    json.dumps(r.to_dict(), allow_nan=False)
