"""Small and multi-part meshes (issue 11 part 4): verdicts under the standard attacks.

    python benchmarks/small_meshes.py table [--models block,cow,multipart] [--seeds 1]
    python benchmarks/small_meshes.py sweep [--models block,cow] [--seeds 1,2]
        [--configs 0.1:32,0.1:16,...]
    python benchmarks/small_meshes.py compare BEFORE.md AFTER.md

``table``: each model marked with the library defaults (``bits``/``band`` left to the
capacity-aware choice) at the strength whose MRMS is ``--budget`` % of the bounding-box
diagonal, then every SPEC §4 standard attack at its levels (simplification 10–70 %,
the three subdivisions; re-topology beside them), verified: verdict (calibrated),
statistic T, bit correlation, alignment method.
``sweep``: explicit band:bits configurations (slots per bit from the planned band sizes)
under the hardest of those attacks, to choose ``MIN_SLOTS_PER_BIT``.
``compare``: two ``table`` outputs (e.g. of the core before and after a change) side by
side, per (model, attack, level, seed).
``multipart`` is ``meshmark.evaluation.synthetic.multipart_mesh()`` (50 parts, radii
1e-3…1); ``stem@N`` is a shared mesh simplified to N faces (as in ``meshmark bench``),
e.g. ``stanford-bunny@3000`` (about 1,500 vertices) beside ``stanford-bunny`` (35,947)
for part 4's aim. Real meshes come from the shared folder (never copied). Prints markdown.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

import meshmark
from meshlab_filters.attacks import run_attack
from meshlab_filters.bench import models
from meshlab_filters.budget import mrms_budget
from meshmark.evaluation.synthetic import multipart_mesh
from meshmark.schemes import get_scheme
from meshmark.watermark import prepare_mark

STANDARD: list[tuple[str, Any]] = (
    [("noise", a) for a in (0.05, 0.1, 0.3, 0.5)]
    + [("smoothing", n) for n in (5, 10, 30, 50)]
    + [("quantization", r) for r in (11, 10, 9, 8, 7)]
    + [("similarity", None)]
    + [("cropping", c) for c in (10, 30, 50)]
    + [("reordering", None)]
    + [("simplification", s) for s in (10, 30, 50, 70)]
    + [("subdivision", k) for k in ("midpoint", "loop", "sqrt3")]
)
#: Not in the standard protocol, measured beside it (issue 11 names it for small scans).
EXTRA: list[tuple[str, Any]] = [("retopology", 1.0)]
HARD: list[tuple[str, Any]] = [("noise", 0.5), ("smoothing", 50), ("quantization", 7),
                               ("cropping", 50), ("simplification", 50),
                               ("simplification", 70)]


def load(model: str) -> tuple[np.ndarray, np.ndarray]:
    """(V (m, 3), F (t, 3)) of a shared mesh by stem, or the synthetic multi-part one."""
    if model == "multipart":
        return multipart_mesh()
    return models.load_model(model)  # a shared mesh by stem; "stem@N": simplified


def marked(V: np.ndarray, F: np.ndarray, budget: float, seed: int,
           **options: Any) -> tuple[np.ndarray, meshmark.Key, float, Any]:
    """(V_w, key, achieved MRMS %, capacity) at the strongest strength within budget."""
    prepared = prepare_mark(V, F, seed=seed, **options)
    s, achieved = mrms_budget(budget)(prepared)
    V_w, key = prepared.apply(s)
    # getattr: the same script measures the core before the capacity-aware defaults
    return V_w, key, achieved, getattr(prepared, "capacity", None)


def read(V: np.ndarray, F: np.ndarray, V_w: np.ndarray, key: meshmark.Key, attack: str,
         level: Any, seed: int) -> dict[str, Any]:
    Va, Fa = run_attack(attack, V_w, F, level, seed)
    t = time.perf_counter()
    r = meshmark.verify(V, F, Va, Fa, key)
    return {"present": r.present, "T": r.statistic, "corr": r.correlation,
            "method": r.registration.get("method", "same faces"),
            "missing": r.missing_fraction, "s": time.perf_counter() - t}


def table(args: argparse.Namespace) -> None:
    print("| model | attack | level | seed | present | T | correlation | alignment | missing |")
    print("|---|---|---|---|---|---|---|---|---|")
    for model in args.models:
        V, F = load(model)
        for seed in args.seeds:
            V_w, key, mrms, cap = marked(V, F, args.budget, seed)
            note = cap.note() if cap is not None else ""
            print(f"| {model} ({len(V)} v) | marked: {key.bits} bits, band {key.band:.3g}, "
                  f"MRMS {mrms:.4f} % {note} | | {seed} | | | | | |", flush=True)
            for attack, level in STANDARD + EXTRA:
                x = read(V, F, V_w, key, attack, level, seed)
                print(f"| {model} | {attack} | {'' if level is None else level} | {seed} | "
                      f"{'yes' if x['present'] else '**no**'} | {x['T']:.2f} | "
                      f"{x['corr']:.3f} | {x['method']} | {x['missing']:.3f} |", flush=True)


def sweep(args: argparse.Namespace) -> None:
    from meshmark.watermark import planned_slots

    sch = get_scheme("meshmark")
    print("| model | band | bits | slots/bit | seed | " + " | ".join(
        f"{a} {'' if lv is None else lv}" for a, lv in HARD) + " |")
    print("|---|---|---|---|---|" + "---|" * len(HARD))
    for model in args.models:
        V, F = load(model)
        for band, bits in args.configs:
            for seed in args.seeds:
                V_w, key, _, _ = marked(V, F, args.budget, seed, band=band, bits=bits)
                sizes = np.bincount(key.labels[key.labels >= 0]).tolist()
                spb = (planned_slots(sch, sizes, band) or 0) / bits
                cells = []
                for attack, level in HARD:
                    x = read(V, F, V_w, key, attack, level, seed)
                    cells.append(f"{'+' if x['present'] else '-'} {x['T']:.1f} / "
                                 f"{x['corr']:.2f}")
                print(f"| {model} | {band} | {bits} | {spb:.1f} | {seed} | "
                      + " | ".join(cells) + " |", flush=True)


def _rows(path: Path) -> dict[tuple[str, ...], list[str]]:
    out = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        c = [x.strip() for x in line.strip().strip("|").split("|")]
        if len(c) == 9 and c[1] not in ("attack", "---"):
            out[tuple(c[:4])] = c[4:]
    return out


def compare(before: Path, after: Path) -> None:
    b, a = _rows(before), _rows(after)
    print("| model | attack | level | seed | before: present, T, corr, alignment "
          "| after: present, T, corr, alignment |")
    print("|---|---|---|---|---|---|")
    for k in a:
        if k in b and b[k][0]:
            x, y = b[k], a[k]
            print(f"| {' | '.join(k)} | {x[0]}, {x[1]}, {x[2]}, {x[3]} "
                  f"| {y[0]}, {y[1]}, {y[2]}, {y[3]} |")
        elif not a[k][0]:  # the "marked:" line of a model
            print(f"| {k[0]} | {k[1]} (before: {b.get(k, [''])[0] or b_marked(b, k)}) "
                  f"| | {k[3]} | | |")


def b_marked(b: dict[tuple[str, ...], list[str]], k: tuple[str, ...]) -> str:
    """The before run's "marked: …" line of the same model (its text differs)."""
    for key in b:
        if key[0].split(" ")[0] == k[0].split(" ")[0] and key[1].startswith("marked"):
            return key[1]
    return "–"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("mode", choices=["table", "sweep", "compare"])
    p.add_argument("files", nargs="*", type=Path, help="compare: BEFORE.md AFTER.md")
    p.add_argument("--models", type=lambda s: s.split(","), default=None)
    p.add_argument("--seeds", type=lambda s: [int(x) for x in s.split(",")], default=[1])
    p.add_argument("--budget", type=float, default=0.02, help="MRMS, %% of the diagonal")
    p.add_argument("--configs", default="0.05:32,0.1:64,0.1:32,0.15:32,0.1:16,0.2:32",
                   type=lambda s: [(float(a), int(b)) for a, b in
                                   (x.split(":") for x in s.split(","))])
    p.add_argument("--meshes", type=Path, default=None, help="shared mesh folder")
    args = p.parse_args(argv)
    if args.meshes is not None:
        models.MESHES_DIR = args.meshes  # the one folder setting the loader reads
    if args.models is None:
        args.models = ["block", "cow", "multipart"] if args.mode == "table" else ["block", "cow"]
    if args.mode == "compare":
        compare(*args.files)
    else:
        (table if args.mode == "table" else sweep)(args)


if __name__ == "__main__":
    main()
