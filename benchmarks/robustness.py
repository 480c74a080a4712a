"""Issue 3's robustness table, recorded in docs/ROBUSTNESS.md (same engine as ``meshmark bench``).

    python benchmarks/robustness.py [--models M,…] [--schemes S,…] [--budget 0.02]
        [--fp-schemes S,…] [--fp-models M,…] [--workers 2] [--cache DIR] [--report-only]

Rows: every attack × level of SPEC §4 (``ATTACK_LEVELS``: the standard benchmark's, the
paper's own, retopology); columns: models at full resolution; cells: correlation (bit
errors), for each scheme at the same MRMS budget. Every cell also reads the attacked
mesh with a wrong key (another seed's key for the same model). False positives: every
unwatermarked shared mesh (all 20), plain and after a few attacks, read with a key made
for it. Also the verify time of stanford-bunny after 70 % of its faces are removed.
Cells are cached (``docs/results/.cache``) under a hash of the spec and of the core's
source, so a re-run after a core change recomputes and an interrupted run resumes.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import sys
import time
from pathlib import Path
from typing import Any

import meshmark
from meshlab_filters.attacks import ATTACK_LEVELS
from meshlab_filters.bench.engine import (
    MESSAGE,
    Calibration,
    Cell,
    ResultCache,
    code_version,
    import_core,
    run_specs,
)
from meshlab_filters.bench.models import load_model, shared_stems
from meshlab_filters.bench.plan import json_level, level_text
from meshlab_filters.bench.report import markdown_table, result_versions, write_csv
from meshmark.detector import statistic_needed

ROOT = Path(__file__).resolve().parents[1]
MODELS = ["cow", "elephant", "decimated-max", "rocker-arm", "hand_closed", "venus-original",
          "camelhead", "fandisk"]
SCHEMES = ["meshmark", "paper", MESSAGE]
#: Schemes of the false-positive reads (the message scheme's key has the same chips).
FP_SCHEMES = ["meshmark", "paper"]
#: Attacks applied to the unwatermarked meshes of the false-positive check.
FP_ATTACKS: list[tuple[str | None, Any]] = [(None, None), ("noise", 0.3),
                                            ("simplification", 50), ("similarity", None)]
#: Attacks whose global eigen-solve is slow on big meshes: computed after the others.
SLOW_ATTACKS = {"spectral_compression"}
BUNNY = ("stanford-bunny", "simplification", 70)
#: The line after which docs/ROBUSTNESS.md is written by hand (kept on every re-write).
HAND_WRITTEN = "<!-- end of the generated tables; the sections below are written by hand -->"


def _names(value: str) -> list[str]:
    return [v.strip() for v in value.split(",") if v.strip()]


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--models", type=_names, default=MODELS)
    p.add_argument("--schemes", type=_names, default=SCHEMES)
    p.add_argument("--fp-schemes", type=_names, default=FP_SCHEMES)
    p.add_argument("--fp-models", type=_names, default=None, help="default: all shared meshes")
    p.add_argument("--budget", type=float, default=0.02)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--cache", type=Path, default=ROOT / "docs" / "results" / ".cache")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "ROBUSTNESS.md")
    p.add_argument("--csv", type=Path, default=ROOT / "docs" / "results" / "robustness.csv")
    p.add_argument("--report-only", action="store_true", help="write from the cache only")
    return p.parse_args(argv)


def table_cells(models: list[str], schemes: list[str], strength: dict[tuple[str, str], float],
                seed: int) -> list[Cell]:
    """Every (model, scheme, attack, level) cell, small models first, slow attacks last
    (largest level first)."""
    order = sorted(models, key=lambda m: len(load_model(m)[0]))
    fast, slow = [], []
    for m in order:
        for s in schemes:
            if (s, m) not in strength:
                continue
            for attack, levels in ATTACK_LEVELS.items():
                for lv in levels:
                    c = Cell(s, m, attack, json_level(lv), strength[s, m], embed_seed=seed,
                             wrong_key=True)
                    (slow if attack in SLOW_ATTACKS else fast).append(c)
    # largest level first within a model: spectral compression memoises its basis, and
    # smaller r of the same connectivity (every scheme's copy) are its first columns
    slow.sort(key=lambda c: (order.index(c.model),
                             -c.level if isinstance(c.level, (int, float)) else 0))
    return fast + slow


def fp_cells(models: list[str], schemes: list[str], seed: int) -> list[Cell]:
    """Unwatermarked meshes, plain and attacked, read with a key made for each."""
    order = sorted(models, key=lambda m: len(load_model(m)[0]))
    return [Cell(s, m, a, lv, float(meshmark.DEFAULT_STRENGTH), embed_seed=seed, mark="none")
            for m in order for s in schemes for a, lv in FP_ATTACKS]


def _cell(res: dict[str, Any] | None) -> str:
    """correlation (bit errors) T statistic, ● present by the calibrated rule (○ not),
    and for a message key ✉ when the message decoded with a valid CRC."""
    if not res:
        return "…"
    if res.get("error"):
        return "err"
    text = (f"{res['correlation']:.2f} ({res['bit_errors']}) "
            f"{res.get('statistic', float('nan')):.1f} {'●' if res['present'] else '○'}")
    if res.get("message_ok") is not None:
        text += " ✉" if res["message_ok"] else " ✗"
    return text


def report(args: argparse.Namespace, version: str, strength: dict, calib: dict,
           cells: list[Cell], results: dict, fps: list[Cell], bunny: Cell | None,
           computed: int, elapsed: float, command: str) -> str:
    """The Markdown of docs/ROBUSTNESS.md."""
    done = sum(1 for c in cells + fps if c in results)
    parts = [
        "# Robustness table (issue 3)\n\n",
        f"Made by `{command}` on {_dt.date.today().isoformat()}; results of code "
        f"version {result_versions([*results.values(), *calib.values()])} (current "
        f"{version}; hash of core/*.py and the attack/distance modules, result count in "
        f"brackets). Every scheme embedded at MRMS ≤ {args.budget} % of the bounding-box "
        f"diagonal (`embed_within_budget`), embedding seed {args.seed}, attack seed 0, "
        f"models at full resolution, default bits (32, fewer on small meshes: the "
        f"capacity-aware defaults; `{MESSAGE}`: a 100-character message, 1,644 coded "
        f"bits). Cell: bit correlation (bit errors), the chip statistic T, then ● when "
        f"present by the calibrated verdict (false-alarm bound min(exp(−T²/2), "
        f"3.178 P(η ≥ T)) ≤ 1e-6, T ≥ {statistic_needed(1e-6):.2f}; SPEC §3) or ○ when "
        f"absent; the paper's rule is correlation ≥ 0.8. "
        f"Message keys: ✉ the message decoded with a valid CRC, ✗ it did not. "
        f"'…' = not computed yet (or the scheme cannot embed on that model), 'err' = the "
        f"attack or verify raised. "
        f"{done}/{len(cells) + len(fps)} cells done; {computed} computed in this run "
        f"({elapsed:.0f} s).\n\n",
        "Machine: 2 cores shared with other experiments; BLAS limited to one thread per "
        "worker, 2 worker processes.\n\n"]
    header = ["attack", "level", *args.models]
    for s in args.schemes:
        parts.append(f"## Scheme `{s}`\n\n")
        dist = ["embedding", "MRMS %"] + [
            f"{calib[s, m]['mrms']:.4f}" if "mrms" in calib.get((s, m), {}) else "…"
            for m in args.models]
        by = {(c.model, c.attack, level_text(c.level)): results.get(c)
              for c in cells if c.scheme == s}
        body = [dist]
        for attack, levels in ATTACK_LEVELS.items():
            for lv in levels:
                body.append([attack, level_text(lv)] + [
                    _cell(by.get((m, attack, level_text(lv)))) for m in args.models])
        parts.append(markdown_table(header, body) + "\n")
        got = [r for r in (results.get(c) for c in cells if c.scheme == s)
               if r and "correlation" in r]
        if got:
            n_ok = sum(r["present"] for r in got)
            n_paper = sum(r["correlation"] >= 0.8 for r in got)
            msg = [r["message_ok"] for r in got if r.get("message_ok") is not None]
            parts.append(f"Detected in {n_ok}/{len(got)} computed cells by the calibrated "
                         f"verdict, {n_paper}/{len(got)} by correlation ≥ 0.8"
                         + (f"; message decoded in {sum(msg)}/{len(msg)}" if msg else "")
                         + ".\n\n")
    parts.append("## False positives\n\n")
    body = []
    for s in args.fp_schemes:
        wrong = [r for r in (results.get(c) for c in cells if c.scheme == s)
                 if r and "wrong_correlation" in r]
        none = [r for r in (results.get(c) for c in fps if c.scheme == s)
                if r and "correlation" in r]
        for label, rs, key in (("watermarked, wrong key, after each attack", wrong,
                                "wrong"), ("unwatermarked (all shared meshes), plain and "
                                           "after noise 0.3 / simplification 50 / similarity",
                                           none, "")):
            corr = [r[f"{key}_correlation" if key else "correlation"] for r in rs]
            pres = [r[f"{key}_present" if key else "present"] for r in rs]
            lfa = [r.get(f"{key}_log10_false_alarm" if key else "log10_false_alarm")
                   for r in rs]
            lfa = [x for x in lfa if x is not None]
            body.append([s, label, len(rs), sum(pres), sum(c >= 0.8 for c in corr),
                         f"{max(corr):.3f}" if corr else "…",
                         f"1e{min(lfa):.1f}" if lfa else "…"])
    parts.append(markdown_table(["scheme", "reads", "count", "present (target 0)",
                                 "corr ≥ 0.8", "largest correlation",
                                 "smallest false-alarm bound"], body) + "\n")
    worst = sorted(((results[c]["correlation"], c) for c in fps
                    if "correlation" in results.get(c, {})), key=lambda t: -t[0])[:5]
    if worst:
        parts.append("Largest correlations of unwatermarked meshes: " + "; ".join(
            f"{c.model} {c.scheme} {c.attack or 'plain'} {level_text(c.level)}: {v:.3f}"
            for v, c in worst) + ".\n\n")
    if bunny is not None and "t_verify" in results.get(bunny, {}):
        r = results[bunny]
        parts.append(
            f"## Verify time, stanford-bunny simplified to 30 % of its faces\n\n"
            f"`meshmark.verify` (registration + remeshing + extraction) of stanford-bunny "
            f"({len(load_model('stanford-bunny')[0])} vertices) after simplification removing "
            f"70 % of the faces ({r['suspect_faces']} faces left): {r['t_verify']:.1f} s "
            f"(one BLAS thread, machine shared); correlation {r['correlation']:.2f}, "
            f"{r['bit_errors']} bit errors.\n")
    return "".join(parts)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    t0 = time.monotonic()
    import_core()
    version = code_version()
    cache = ResultCache(args.cache / "cells.jsonl")
    compute = not args.report_only
    fp_models = args.fp_models or shared_stems()
    calibs = [Calibration(s, m, args.budget, args.seed) for m in args.models
              for s in args.schemes] + [Calibration("meshmark", BUNNY[0], args.budget,
                                                    args.seed)]
    cal, n1 = run_specs(calibs, cache, version=version, workers=args.workers,
                        label="calibrate", compute=compute)
    calib = {(c.scheme, c.model): cal[c] for c in calibs if c in cal}
    strength = {k: v["strength"] for k, v in calib.items() if "strength" in v}
    cells = table_cells(args.models, args.schemes, strength, args.seed)
    bunny = None
    if ("meshmark", BUNNY[0]) in strength:
        bunny = Cell("meshmark", BUNNY[0], BUNNY[1], BUNNY[2], strength["meshmark", BUNNY[0]],
                     embed_seed=args.seed)
    fps = fp_cells(fp_models, args.fp_schemes, args.seed)
    # the table's fast cells, the bunny timing, the false-positive reads, then slow cells
    fast = [c for c in cells if c.attack not in SLOW_ATTACKS]
    slow = [c for c in cells if c.attack in SLOW_ATTACKS]
    specs = fast + ([bunny] if bunny else []) + fps + slow
    results, n2 = run_specs(specs, cache, version=version, workers=args.workers,
                            label="robustness", compute=compute)
    command = "python benchmarks/robustness.py " + " ".join(argv if argv is not None
                                                            else sys.argv[1:])
    text = report(args, version, strength, calib, cells, results, fps, bunny, n1 + n2,
                  time.monotonic() - t0, command.strip())
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if args.out.exists():  # the sections written by hand follow the generated tables
        old = args.out.read_text()
        if HAND_WRITTEN in old:
            text = text.rstrip("\n") + "\n\n" + old[old.index(HAND_WRITTEN):]
    args.out.write_text(text)
    args.csv.parent.mkdir(parents=True, exist_ok=True)
    recs = [{"kind": "table" if c in cells else ("bunny" if c == bunny else "unwatermarked"),
             "scheme": c.scheme, "model": c.model, "attack": c.attack or "none",
             "level": level_text(c.level), "strength": c.strength, **results.get(c, {})}
            for c in specs]
    write_csv(args.csv, recs, ["kind", "scheme", "model", "attack", "level", "strength",
                               "correlation", "bit_errors", "statistic", "log10_false_alarm",
                               "present", "present_paper", "message_ok", "wrong_correlation",
                               "wrong_log10_false_alarm", "wrong_present", "suspect_faces",
                               "t_attack", "t_verify", "version", "error"])
    if bunny is not None and "t_verify" in results.get(bunny, {}):
        print(f"verify time, stanford-bunny simplified to 30 %: "
              f"{results[bunny]['t_verify']:.1f} s")
    print(f"{args.out}: {sum(c in results for c in specs)}/{len(specs)} cells; "
          f"{n1 + n2} computed now in {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
