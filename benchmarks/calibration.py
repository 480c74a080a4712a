"""Calibration of the verdict (issue 11): is the false-alarm probability a true bound?

    .venv/bin/python benchmarks/calibration.py [--models cow,block,elephant,fandisk]
        [--keys 300] [--no-meshlab] [--no-positives]

Negative reads — suspects that do *not* carry the mark of the key they are read with:

* ``unmarked``: the original, untouched or under an attack of every family (noise,
  smoothing, quantization, similarity, cropping, re-ordering, umbrella smoothing, and,
  with pymeshlab, simplification, Loop subdivision, decimation then MeshLab's cotangent
  Laplacian ×3 then pose, and umbrella ×9 then 20 % simplification), read with key A
  (seed 1);
* ``other key``: a copy marked with key B (seed 2) under the same attacks, read with key
  A, and a copy marked with A read with B (each with its own partition and frame);
* ``random keys``: every reading above, and those of copies marked with A, read again
  with ``--keys`` random keys (seeds 10⁶ + i) on the same partition: the frame, the
  alignment and the compensation do not depend on the chips, so they are computed once
  (``meshmark.extraction.slot_readings``) and only the keyed slot layout, chips and bits
  vary. Given the readings these are exact draws from the null.

For p = 1e-1, 1e-2, 1e-3 the table gives the fraction of negatives whose false-alarm
bound is ≤ p, with its binomial standard error sqrt(p(1−p)/n) at p (the fraction of a
calibrated rule is ≤ p; this one, a bound, is below it), and the count
below 1e-6 (the default limit: must be 0). Then positives: copies marked with key A
under the SPEC §4 attacks and the issue's cases, with the statistic T, its bound and the
paper's bit correlation. Prints Markdown; writes no file.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import meshmark
from meshmark.defaults import DEFAULT_THRESHOLD
from meshmark.detector import chip_statistic, detect, false_alarm_bound
from meshmark.evaluation import attacks as core_attacks
from meshmark.extraction import (
    SlotReadings,
    despread,
    sign_units,
    slot_amplitudes,
    slot_readings,
)
from meshmark.keyed import keyed_signs
from meshmark.mesh import bbox_diagonal
from meshmark.schemes import get_scheme, slot_layout
from meshmark.verification import align_suspect
from meshmark.watermark import spectral_frame

# the shared meshes, beside the project (SPEC §6: never copied into it)
MESHES = Path(__file__).resolve().parents[2] / "shared" / "meshes"
P_LEVELS = (1e-1, 1e-2, 1e-3)
LIMIT = 1e-6
RANDOM_KEY_BASE = 1_000_000

# Negative attacks: (name, level); None = no attack. pymeshlab ones are flagged.
NUMPY_ATTACKS: list[tuple[str | None, Any]] = [
    (None, None), ("noise", 0.3), ("noise", 0.5), ("smoothing", 10), ("smoothing", 50),
    ("quantization", 8), ("similarity", None), ("cropping", 30), ("reordering", None),
    ("umbrella_smoothing", 10),
]
# the last two are resampled *and* smoothed, in both orders: the vertex reading chooses
# between its two fits there (``extraction.vertex_readings``), by a rule that must not
# see the key's signs
MESHLAB_ATTACKS: list[tuple[str, Any]] = [("simplification", 50), ("subdivision", "loop"),
                                          ("decimate_smooth_pose", (50, 3)),
                                          ("smooth_then_simplify", (9, 20))]

# Positives: SPEC §4 attacks (the strongest benchmark levels and some middle ones).
POSITIVE_ATTACKS: list[tuple[str, Any]] = [
    ("noise", 0.5), ("smoothing", 50), ("quantization", 7), ("similarity", None),
    ("cropping", 50), ("reordering", None), ("umbrella_smoothing", 13),
]
POSITIVE_MESHLAB: list[tuple[str, Any]] = [
    ("simplification", 70), ("simplification", 90), ("subdivision", "loop"),
    ("retopology", 1.0),
]


@dataclass
class Model:
    """One shared model with its keys A (seed 1) and B (seed 2) and their frames."""

    name: str
    V: np.ndarray
    F: np.ndarray
    marks: dict[str, np.ndarray]
    keys: dict[str, meshmark.Key]
    frames: dict[str, Any]


def load(name: str) -> Model:
    from meshlab_filters.io import load_mesh

    mesh = load_mesh(MESHES / name)
    V, F = np.asarray(mesh.V, dtype=np.float64), np.asarray(mesh.F, dtype=np.int64)
    marks, keys, frames = {}, {}, {}
    for tag, seed in (("A", 1), ("B", 2)):
        marks[tag], keys[tag] = meshmark.embed(V, F, seed=seed)
        k = keys[tag]
        frames[tag] = spectral_frame(V, F, k.labels, get_scheme(k.scheme), k.band)
    return Model(name, V, F, marks, keys, frames)


def attack(name: str | None, level: Any, V: np.ndarray, F: np.ndarray, seed: int = 0
           ) -> tuple[np.ndarray, np.ndarray]:
    if name is None:
        return V, F
    if name in core_attacks.ATTACKS:
        return core_attacks.ATTACKS[name].function(V, F, level, seed)
    from meshlab_filters.attacks import run_attack

    return run_attack(name, V, F, level, seed=seed)


def read(model: Model, tag: str, Vs: np.ndarray, Fs: np.ndarray
         ) -> tuple[list[SlotReadings], dict[str, Any]]:
    """Slot readings of the suspect with key ``tag``'s frame (what ``verify`` computes)."""
    key, frame = model.keys[tag], model.frames[tag]
    V_hat, missing, info, resampled = align_suspect(model.V, model.F, V_suspect=Vs,
                                                    F_suspect=Fs)
    rd = slot_readings(get_scheme(key.scheme), key, model.V, model.F, V_hat, missing, frame,
                       tangential=resampled is None, resampled=resampled)
    return rd, info


def keyed_read(key: meshmark.Key, frame: Any, readings: list[SlotReadings]
               ) -> dict[str, Any]:
    """The verdict numbers of ``verify`` for key ``key`` from the slot readings."""
    sch = get_scheme(key.scheme)
    layout = slot_layout(sch, [b.B.shape[1] for b in frame.bases], key.bits, key.seed)
    soft = despread(readings, layout, key.bits)
    det = detect(np.where(soft >= 0, 1, -1), key.watermark, threshold=DEFAULT_THRESHOLD,
                 seed=key.seed)
    T = chip_statistic(*sign_units(sch, layout, key.watermark, slot_amplitudes(readings)))
    p, lg = false_alarm_bound(T)
    out = {"T": T, "p": p, "log10": lg, "corr": det.correlation, "errors": det.bit_errors,
           "bits": key.bits, "fpp": det.false_positive_probability}
    if key.message is not None and key.ecc is not None:
        from meshmark.payload import decode_message

        out["message"] = decode_message(soft, key.ecc)
    return out


def random_key_log10(key: meshmark.Key, frame: Any, readings: list[SlotReadings],
                     count: int) -> np.ndarray:
    """(count,) log10 false-alarm bounds of ``count`` random keys on the same readings.

    Only what a key's seed changes besides the partition is redrawn: the slot
    permutation, the chips and (for a bit payload) the watermark bits.
    """
    sch = get_scheme(key.scheme)
    sizes = [b.B.shape[1] for b in frame.bases]
    amps = slot_amplitudes(readings)
    out = np.empty(count)
    for i in range(count):
        seed = RANDOM_KEY_BASE + i
        layout = slot_layout(sch, sizes, key.bits, seed)
        W = key.watermark if key.message is not None else keyed_signs(seed, "watermark",
                                                                      key.bits)
        out[i] = false_alarm_bound(chip_statistic(*sign_units(sch, layout, W, amps)))[1]
    return out


def summary_rows(groups: dict[str, list[float]]) -> list[str]:
    rows = []
    total: list[float] = []
    for name, vals in groups.items():
        total += vals
        rows.append(_row(name, np.asarray(vals)))
    rows.append(_row("**all negatives**", np.asarray(total)))
    return rows


def _row(name: str, lg: np.ndarray) -> str:
    n = len(lg)
    cells = []
    for p in P_LEVELS:
        f = float((lg <= math.log10(p)).mean()) if n else 0.0
        sigma = math.sqrt(p * (1 - p) / n) if n else 0.0
        ok = "✓" if f <= p + 3 * sigma else "✗"
        cells.append(f"{f:.5f} ± {sigma:.5f} {ok}")
    below = int((lg <= math.log10(LIMIT)).sum())
    return (f"| {name} | {n} | " + " | ".join(cells) + f" | {below} | "
            f"{10 ** lg.min():.2e} |")


def _pm_mesh(V: np.ndarray, F: np.ndarray) -> Any:
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
    return ms


def _pm_arrays(ms: Any) -> tuple[np.ndarray, np.ndarray]:
    m = ms.current_mesh()
    return (np.asarray(m.vertex_matrix(), dtype=np.float64),
            np.asarray(m.face_matrix(), dtype=np.int64))


def laplacian(V: np.ndarray, F: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """MeshLab's ``apply_coord_laplacian_smoothing`` (default cotangent weights) × steps."""
    ms = _pm_mesh(V, F)
    ms.apply_filter("apply_coord_laplacian_smoothing", stepsmoothnum=int(steps))
    return _pm_arrays(ms)


def decimate_smooth_pose(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The issue's combined attack: decimate to 50 %, 3 Laplacian steps, rotate and scale
    (the attack table's ``decimate_smooth_pose`` at (50, 3), seed 0)."""
    from meshlab_filters.attacks import run_attack

    return run_attack("decimate_smooth_pose", V, F, (50, 3), seed=0)


def bbox_noise(V: np.ndarray, F: np.ndarray, fraction: float, seed: int = 0
               ) -> tuple[np.ndarray, np.ndarray]:
    """Uniform random displacement in ±fraction × bounding-box diagonal per coordinate."""
    rng = np.random.default_rng(seed)
    a = fraction * bbox_diagonal(V)
    return V + rng.uniform(-a, a, V.shape), F


def positive_row(model: str, case: str, key: meshmark.Key, r: dict[str, Any]) -> str:
    present = r["log10"] <= math.log10(LIMIT)
    msg = ""
    if "message" in r:
        msg = f" | {r['message']!r}" if r["message"] is not None else " | CRC failed"
    else:
        msg = " | –"
    return (f"| {model} | {case} | {r['bits']} | {r['T']:.2f} | {r['p']:.2e} "
            f"(10^{r['log10']:.1f}) | {r['corr']:.3f} ({r['errors']}) | {r['fpp']:.1e} | "
            f"{'PRESENT' if present else 'absent'} | "
            f"{'present' if r['corr'] >= DEFAULT_THRESHOLD else 'absent'}{msg} |")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--models", default="cow.obj,block.off,elephant.obj,fandisk.obj")
    p.add_argument("--keys", type=int, default=300,
                   help="random keys per reading (default 300)")
    p.add_argument("--no-meshlab", action="store_true", help="numpy attacks only")
    p.add_argument("--no-positives", action="store_true")
    args = p.parse_args(argv)
    t_start = time.perf_counter()
    neg_attacks = NUMPY_ATTACKS + ([] if args.no_meshlab else MESHLAB_ATTACKS)
    groups: dict[str, list[float]] = defaultdict(list)
    positives: list[str] = []
    for name in [m.strip() for m in args.models.split(",") if m.strip()]:
        t0 = time.perf_counter()
        model = load(name)
        stem = name.rsplit(".", 1)[0]
        for att, level in neg_attacks:
            for host in ("unmarked", "A", "B"):
                Vh = model.V if host == "unmarked" else model.marks[host]
                Vs, Fs = attack(att, level, Vh, model.F)
                # key A reads every host but its own mark (a positive, done below); key B
                # reads A's mark: another key's mark, with another partition and frame
                for tag in ("A", "B") if host == "A" else ("A",):
                    rd, _ = read(model, tag, Vs, Fs)
                    key, frame = model.keys[tag], model.frames[tag]
                    if host != tag:
                        kind = "unmarked" if host == "unmarked" else "other key's mark"
                        groups[f"{kind}, read with key A or B"].append(
                            keyed_read(key, frame, rd)["log10"])
                    # random keys on the same readings: the null for every host, even the
                    # copy marked with this frame's own key
                    label = "unmarked" if host == "unmarked" else f"marked with {host}"
                    groups[f"random keys, {label}"].extend(
                        random_key_log10(key, frame, rd, args.keys).tolist())
        print(f"<!-- {name}: {len(neg_attacks)} attacks done in "
              f"{time.perf_counter() - t0:.0f} s -->", flush=True)
        if args.no_positives:
            continue
        key, frame = model.keys["A"], model.frames["A"]
        cases: list[tuple[str, Any]] = [(f"{a} {lv if lv is not None else '–'}", (a, lv))
                                        for a, lv in POSITIVE_ATTACKS]
        if not args.no_meshlab:
            cases += [(f"{a} {lv}", (a, lv)) for a, lv in POSITIVE_MESHLAB]
            cases += [("MeshLab Laplacian ×5", "lap5"),
                      ("decimate 50 %, Laplacian ×3, rotate+scale", "combo")]
        cases += [("uniform noise ±0.3 % of bbox diagonal", "bbox")]
        for label, spec in cases:
            Vw = model.marks["A"]
            try:
                if spec == "lap5":
                    Vs, Fs = laplacian(Vw, model.F, 5)
                elif spec == "combo":
                    Vs, Fs = decimate_smooth_pose(Vw, model.F)
                elif spec == "bbox":
                    Vs, Fs = bbox_noise(Vw, model.F, 0.003)
                else:
                    Vs, Fs = attack(spec[0], spec[1], Vw, model.F)
                rd, _ = read(model, "A", Vs, Fs)
                positives.append(positive_row(stem, label, key, keyed_read(key, frame, rd)))
            except Exception as exc:  # noqa: BLE001 - one failing case is reported, not fatal
                positives.append(f"| {stem} | {label} | error: {type(exc).__name__}: {exc} |")
        print(f"<!-- {name}: positives done, {time.perf_counter() - t0:.0f} s -->", flush=True)

    # the message case: 'ACME 2026' on cow, MeshLab's Laplacian × 5, several seeds
    if not args.no_positives and not args.no_meshlab:
        from meshmark.payload import encode_message

        cow = MESHES / "cow.obj"
        if cow.exists():
            from meshlab_filters.io import load_mesh

            mesh = load_mesh(cow)
            V, F = np.asarray(mesh.V, dtype=np.float64), np.asarray(mesh.F, dtype=np.int64)
            k = len(encode_message("ACME 2026")[0])
            for seed in range(1, 6):
                Vw, key = meshmark.embed(V, F, seed=seed, message="ACME 2026")
                Vs, Fs = laplacian(Vw, F, 5)
                res = meshmark.verify(V, F, Vs, Fs, key)
                paper = meshmark.verify(V, F, Vs, Fs, key, threshold=DEFAULT_THRESHOLD)
                r = {"T": res.statistic, "p": res.false_alarm_probability,
                     "log10": res.log10_false_alarm, "corr": res.correlation,
                     "errors": res.bit_errors, "bits": res.bits,
                     "fpp": res.false_positive_probability, "message": res.message}
                assert res.present == (res.log10_false_alarm <= math.log10(LIMIT))
                assert paper.present == (res.correlation >= DEFAULT_THRESHOLD)
                positives.append(positive_row(
                    "cow", f"'ACME 2026' ({k} bits), seed {seed}, MeshLab Laplacian ×5",
                    key, r))

    print("\n## Negative reads\n")
    print("| negatives | reads | ≤ 1e-1 (frac ± σ at p) | ≤ 1e-2 | ≤ 1e-3 | ≤ 1e-6 "
          "(must be 0) | smallest bound |")
    print("|---|---|---|---|---|---|---|")
    for row in summary_rows(groups):
        print(row)
    if positives:
        print("\n## Positives (copies marked with key A)\n")
        print("| model | attack | bits | T | false-alarm bound | correlation (errors) | "
              "binomial FPP | verdict (≤ 1e-6) | paper rule (≥ 0.8) | message |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for row in positives:
            print(row)
    print(f"\nTotal time {time.perf_counter() - t_start:.0f} s.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
