"""``meshmark bench``: plan, calibrate, run (cached, 2 processes), write tables and figures."""

from __future__ import annotations

import time
from pathlib import Path

from meshlab_filters.bench import plan, report
from meshlab_filters.bench.engine import (
    ADAPTIVE,
    Calibration,
    Cell,
    ResultCache,
    adaptive_supported,
    code_version,
    import_core,
    run_specs,
)
from meshlab_filters.bench.models import capped_model, load_model
from meshlab_filters.bench.run import BenchOptions, BenchRun
from meshmark.errors import MeshmarkError


#: Default output folder: ``docs/results`` of the project.
def _schemes(opts: BenchOptions) -> tuple[list[str], str]:
    schemes = list(opts.schemes or (plan.QUICK_SCHEMES if opts.quick else plan.BENCH_SCHEMES))
    if ADAPTIVE in schemes:
        return schemes, "meshmark-adaptive requested explicitly"
    if opts.adaptive is False or "meshmark" not in schemes:
        return schemes, "meshmark-adaptive not requested"
    if opts.adaptive is None and opts.quick:
        return schemes, "meshmark-adaptive skipped in --quick mode"
    if adaptive_supported():
        schemes.insert(schemes.index("meshmark") + 1, ADAPTIVE)
        return schemes, "meshmark-adaptive: meshmark.embed(..., adaptive=True) accepted"
    return schemes, ("meshmark-adaptive skipped: meshmark.embed(..., adaptive=True) is not "
                     "accepted by the core yet")


def _rows(models: list[str], opts: BenchOptions) -> list[plan.Row]:
    tables = set(opts.tables or plan.TABLES)
    unknown = tables - set(plan.TABLES)
    if unknown:
        raise MeshmarkError(f"unknown table(s) {sorted(unknown)}; valid: {plan.TABLES}")
    rows: list[plan.Row] = []
    for model in models:
        rows += plan.standard_rows(model, opts.quick)
        rows += plan.paper_rows(model, len(load_model(model)[0]), opts.quick)
    rows = [r for r in rows if r.table in tables]
    if opts.attacks:
        rows = [r for r in rows if r.attack in opts.attacks]
    return rows


def _figure_cells(model: str, schemes: list[str], strength: dict[tuple[str, str], float],
                  opts: BenchOptions) -> dict[str, list[Cell]]:
    """Detector-response, FP/FN-against-threshold and strength-sweep cells."""
    fig_schemes = [s for s in ("meshmark", "paper") if (s, model) in strength]
    out: dict[str, list[Cell]] = {"responses": [], "fpfn": [], "sweep": []}
    for s in fig_schemes:
        out["responses"] += [
            Cell(s, model, a, plan.json_level(lv), strength[s, model], seed=opts.attack_seed,
                 embed_seed=opts.seed, responses=True) for a, lv in plan.RESPONSE_ATTACKS]
    runs = opts.fp_runs if opts.fp_runs is not None else (20 if opts.quick else 500)
    if fig_schemes and runs > 0:
        s = fig_schemes[0]
        for i in range(runs):
            out["fpfn"].append(Cell(s, model, "noise", plan.FPFN_NOISE, strength[s, model],
                                    seed=i, embed_seed=opts.seed, wrong_key=True))
            out["fpfn"].append(Cell(s, model, "noise", plan.FPFN_NOISE, strength[s, model],
                                    seed=i, embed_seed=opts.seed, mark="none"))
    if opts.sweep:
        for s in fig_schemes:
            for f in plan.SWEEP_FACTORS:
                st = float(f"{f * strength[s, model]:.6g}")
                out["sweep"] += [Cell(s, model, a, lv, st, seed=opts.attack_seed,
                                      embed_seed=opts.seed, measure_mrms=True)
                                 for a, lv in plan.SWEEP_ATTACKS]
    return out


def run_bench(opts: BenchOptions) -> BenchRun:
    """Run (or resume) the benchmark and write its tables and figures under ``opts.out``."""

    t0 = time.monotonic()
    import_core()
    version = code_version()
    schemes, adaptive_note = _schemes(opts)
    stems = opts.models or (plan.QUICK_MODELS if opts.quick else plan.BENCH_MODELS)
    models = [m if "@" in m else capped_model(m) for m in stems]
    rows = _rows(models, opts)
    cache = ResultCache(Path(opts.cache or Path(opts.out) / ".cache") / "cells.jsonl")

    calibs = [Calibration(s, m, opts.budget, opts.seed) for m in models for s in schemes]
    compute = not opts.report_only
    cal_res, n_cal = run_specs(calibs, cache, version=version, workers=opts.workers,
                               label="calibrate", compute=compute)
    calibrations = {(c.scheme, c.model): cal_res[c] for c in calibs if c in cal_res}
    strength = {k: v["strength"] for k, v in calibrations.items() if "strength" in v}

    row_cells: dict[tuple[plan.Row, str], Cell] = {}
    for m in models:
        for s in schemes:
            if (s, m) not in strength:
                continue
            for r in rows:
                if r.model == m:
                    row_cells[r, s] = Cell(s, m, r.attack, r.level, strength[s, m],
                                           seed=opts.attack_seed, embed_seed=opts.seed)
    fig_model = "cow" if "cow" in models else models[0]
    figure_cells = _figure_cells(fig_model, schemes, strength, opts) if opts.figures else {}
    # cheap and central first; the slow spectral compression (dense eigh) last
    specs = [c for (r, _), c in row_cells.items() if r.table != "table4"]
    specs += [c for cs in figure_cells.values() for c in cs]
    specs += [c for (r, _), c in row_cells.items() if r.table == "table4"]
    results, n_cells = run_specs(specs, cache, version=version, workers=opts.workers,
                                 label="cells", compute=compute)
    run = BenchRun(opts, version, schemes, models, rows, calibrations, results, row_cells,
                   figure_cells, n_cal + n_cells, 0.0, adaptive_note)
    run.elapsed = time.monotonic() - t0
    run.files = report.write_all(run)
    return run
