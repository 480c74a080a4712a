"""Tables of a bench run: CSV files and Markdown, under the run's output folder."""

from __future__ import annotations

import csv
import datetime as _dt
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from meshlab_filters.bench.plan import TABLES, level_text
from meshlab_filters.bench.run import BenchRun, fpfn_rates, model_label
from meshmark.detector import statistic_needed

#: Thresholds at which false-positive / false-negative rates are tabulated.
FPFN_THRESHOLDS = [0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]

TABLE_TITLES = {
    "standard": "Standard benchmark (Wang et al. 2010, SPEC §4): correlation / BER",
    "table2": "Paper table 2: umbrella smoothing (λ = 1), correlation",
    "noise": "Noise: uniform (benchmark levels) and Gaussian (paper table 3 levels), correlation",
    "table4": "Paper table 4: global spectral compression, r scaled to our vertex count, "
              "correlation",
    "table5": "Paper table 5: umbrella smoothing then simplification, correlation",
}


def fmt(x: Any, digits: int = 3) -> str:
    """Number formatting for tables ("" for None, "nan" kept)."""
    if x is None:
        return ""
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        return f"{x:.{digits}g}" if abs(x) < 1e-3 and x != 0 else f"{x:.{digits}f}"
    return str(x)


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """A GitHub Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def write_csv(path: Path, records: list[dict[str, Any]], fields: list[str]) -> Path:
    """Write records (dicts) as CSV with the given columns."""
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        for r in records:
            w.writerow({k: r.get(k, "") for k in fields})
    return path


# --------------------------------------------------------------------------- records

CELL_FIELDS = ["table", "model", "attack", "level", "note", "scheme", "strength", "correlation",
               "bit_errors", "bits", "ber", "present", "present_paper", "statistic",
               "log10_false_alarm", "suspect_vertices", "suspect_faces",
               "t_attack", "t_verify", "paper_proposed", "paper_cayre", "paper_ohbuchi", "error"]
CAL_FIELDS = ["model", "scheme", "vertices", "faces", "strength", "mrms", "D", "G", "msdm2",
              "t_embed", "error"]


def cell_records(run: BenchRun) -> list[dict[str, Any]]:
    """One record per (table row, scheme) with the measured and published numbers."""
    out = []
    for (row, scheme), cell in run.row_cells.items():
        res = run.cells.get(cell, {})
        rec = {"table": row.table, "model": row.model, "attack": row.attack or "none",
               "level": level_text(row.level), "note": row.note, "scheme": scheme,
               "strength": cell.strength, **{k: res.get(k) for k in (
                   "correlation", "bit_errors", "bits", "ber", "present", "present_paper",
                   "statistic", "log10_false_alarm", "suspect_vertices", "suspect_faces",
                   "t_attack", "t_verify", "error")}}
        if row.paper:
            rec.update(paper_proposed=row.paper[0], paper_cayre=row.paper[1],
                       paper_ohbuchi=row.paper[2])
        out.append(rec)
    return out


def calibration_records(run: BenchRun) -> list[dict[str, Any]]:
    """One record per (model, scheme) embedding: strength and distortion."""
    return [{"model": m, "scheme": s, **run.calibrations[s, m]}
            for m in run.models for s in run.schemes if (s, m) in run.calibrations]


# --------------------------------------------------------------------------- markdown


def _cell_text(rec: dict[str, Any] | None, with_ber: bool) -> str:
    if rec is None:
        return ""
    if rec.get("error"):
        return "error"
    if rec.get("correlation") is None:
        return "…"
    corr = f"{rec['correlation']:.2f}"
    text = f"{corr} / {rec['ber']:.2f}" if with_ber else corr
    if rec.get("statistic") is None:  # a cell of CELL_FORMAT 1: correlation only
        return text
    return f"{text} {rec['statistic']:.1f} {'●' if rec.get('present') else '○'}"


#: What a table cell says (written above every table of cells).
CELL_LEGEND = ("Cell: bit correlation (/ bit error rate in the standard table), the chip "
               "statistic T, ● present / ○ absent by the calibrated verdict (false-alarm "
               f"bound ≤ 1e-6, T ≥ {statistic_needed(1e-6):.2f}; SPEC §3). The paper's rule "
               "is correlation ≥ 0.8.")


def table_markdown(records: list[dict[str, Any]], table: str, schemes: list[str]) -> str:
    """One Markdown table per model for ``table``: rows = attack levels, columns = schemes."""

    recs = [r for r in records if r["table"] == table]
    if not recs:
        return ""
    with_ber = table == "standard"
    paper_cols = table != "standard" and any(r.get("paper_proposed") is not None for r in recs)
    out = [f"## {TABLE_TITLES[table]}\n\n{CELL_LEGEND}\n"]
    for model in dict.fromkeys(r["model"] for r in recs):
        lines = {}
        for r in recs:
            if r["model"] == model:
                lines.setdefault((r["attack"], r["level"], r["note"]), {})[r["scheme"]] = r
        header = ["attack", "level", *schemes]
        if paper_cols:
            header += ["published proposed", "published [21] cayre", "published [6] ohbuchi"]
        body = []
        for (attack, level, note), by in lines.items():
            row = [attack, level + (f" ({note})" if note and table != "noise" else "")]
            row += [_cell_text(by.get(s), with_ber) for s in schemes]
            if paper_cols:
                any_rec = next(iter(by.values()))
                row += [fmt(any_rec.get(k), 4) for k in
                        ("paper_proposed", "paper_cayre", "paper_ohbuchi")]
            body.append(row)
        out.append(f"### {model_label(model)}\n\n" + markdown_table(header, body))
    return "\n".join(out) + "\n"


def summary_markdown(records: list[dict[str, Any]], schemes: list[str]) -> str:
    """Per table and scheme: cells, mean correlation, cells detected by the calibrated
    verdict and by the paper's rule (≥ 0.8), cells best or tied best (by correlation)."""
    header = ["table", "scheme", "cells", "mean corr", "mean BER", "detected (calibrated)",
              "detected (≥ 0.8)", "best or tied"]
    body = []
    for table in TABLES:
        recs = [r for r in records if r["table"] == table and r.get("correlation") is not None]
        if not recs:
            continue
        best: dict[tuple, float] = {}
        for r in recs:
            k = (r["model"], r["attack"], r["level"])
            best[k] = max(best.get(k, -2.0), r["correlation"])
        for s in schemes:
            rs = [r for r in recs if r["scheme"] == s]
            if not rs:
                continue
            corr = np.array([r["correlation"] for r in rs])
            ber = np.array([r["ber"] for r in rs])
            n_best = sum(r["correlation"] >= best[(r["model"], r["attack"], r["level"])] - 1e-9
                         for r in rs)
            calibrated = [r for r in rs if r.get("statistic") is not None]
            n_cal = (f"{sum(bool(r['present']) for r in calibrated)}/{len(calibrated)}"
                     if calibrated else "–")
            body.append([table, s, len(rs), f"{corr.mean():.3f}", f"{ber.mean():.3f}",
                         n_cal, f"{int((corr >= 0.8).sum())}/{len(rs)}",
                         f"{n_best}/{len(rs)}"])
    return markdown_table(header, body)


def distortion_markdown(records: list[dict[str, Any]]) -> str:
    """Strength and distortion of every embedding (MRMS, D, G, MSDM2)."""

    header = ["model", "vertices", "scheme", "strength (× diag)", "MRMS %", "D", "G", "MSDM2",
              "embed s"]
    body = [[model_label(r["model"]), r.get("vertices", ""), r["scheme"],
             fmt(r.get("strength"), 4), fmt(r.get("mrms"), 4), fmt(r.get("D"), 3),
             fmt(r.get("G"), 3), fmt(r.get("msdm2"), 4), fmt(r.get("t_embed"), 1)]
            if not r.get("error") else [model_label(r["model"]), "", r["scheme"], "error",
                                        r["error"], "", "", "", ""]
            for r in records]
    return markdown_table(header, body)


def fpfn_markdown(run: BenchRun) -> str:
    """False-negative and false-positive rates at a few thresholds."""
    true, wrong, none = fpfn_rates(run)
    if not len(true):
        return ""
    cell = run.figure_cells["fpfn"][0]
    neg = np.concatenate([wrong, none])
    head = (f"{len(true)} runs of uniform noise {cell.attack} {cell.level} % of d̄ on "
            f"{cell.model}, scheme {cell.scheme}, one embedding, noise seeds 0…{len(true) - 1}."
            f" False negatives: watermarked + noise read absent. False positives: "
            f"unwatermarked + noise ({len(none)}) or watermarked + noise read with a wrong key "
            f"({len(wrong)}), read present.\n\n"
            f"Correlations: watermarked min {true.min():.3f}, mean {true.mean():.3f}; "
            f"wrong key max {wrong.max() if len(wrong) else float('nan'):.3f}; "
            f"unwatermarked max {none.max() if len(none) else float('nan'):.3f}.\n\n")
    body = [[f"{t:.1f}", f"{(true < t).mean():.3f}",
             f"{(neg >= t).mean():.3f}" if len(neg) else ""] for t in FPFN_THRESHOLDS]
    return head + _fpfn_calibrated(run) + markdown_table(
        ["threshold", "false-negative rate", "false-positive rate"], body)


def _fpfn_calibrated(run: BenchRun) -> str:
    """The same runs judged by the calibrated verdict (one line; empty for old cells)."""
    marked, negatives = [], []
    for c in run.figure_cells.get("fpfn", []):
        res = run.cells.get(c, {})
        if "statistic" not in res:
            continue
        if c.mark == "true":
            marked.append(bool(res["present"]))
            if "wrong_present" in res:
                negatives.append(bool(res["wrong_present"]))
        else:
            negatives.append(bool(res["present"]))
    if not marked:
        return ""
    return (f"Calibrated verdict (false-alarm bound ≤ 1e-6): false negatives "
            f"{len(marked) - sum(marked)}/{len(marked)}, false positives "
            f"{sum(negatives)}/{len(negatives)}. By the paper's threshold:\n\n")


def result_versions(results: Iterable[dict[str, Any]]) -> str:
    """The code versions the results were computed with, most frequent first."""
    from collections import Counter

    count = Counter(r.get("version") or "?" for r in results)
    return ", ".join(f"{v} ({n})" for v, n in count.most_common())


def _header(run: BenchRun, command: str) -> str:
    o = run.options
    versions = result_versions([*run.cells.values(), *run.calibrations.values()])
    return (f"Made by `{command}` on {_dt.date.today().isoformat()}; results of code "
            f"version {versions} (current: {run.version}); MRMS budget {o.budget} % for "
            f"every scheme; embedding seed {o.seed}, attack seed {o.attack_seed}; 32-bit "
            f"watermarks; models simplified to 10,000 faces when larger. "
            f"{run.adaptive_note}. {run.computed} results computed now, the rest from the "
            f"cache; {run.elapsed:.0f} s.\n\n")


def command_line(run: BenchRun) -> str:
    """The ``meshmark bench`` command that reproduces the run."""
    o = run.options
    parts = ["meshmark bench"]
    if o.quick:
        parts.append("--quick")
    for flag, val in (("--models", o.models), ("--schemes", o.schemes),
                      ("--attacks", o.attacks), ("--tables", o.tables)):
        if val:
            parts.append(f"{flag} {','.join(val)}")
    if o.fp_runs is not None:
        parts.append(f"--fp-runs {o.fp_runs}")
    if o.budget != 0.02:
        parts.append(f"--budget {o.budget}")
    if not o.figures:
        parts.append("--no-figures")
    if o.report_only:
        parts.append("--report-only")
    return " ".join(parts)


def write_all(run: BenchRun) -> list[Path]:
    """Write every CSV, Markdown table and figure of a run; returns the paths."""
    out = Path(run.options.out)
    out.mkdir(parents=True, exist_ok=True)
    recs = cell_records(run)
    cals = calibration_records(run)
    files = [write_csv(out / "bench_cells.csv", recs, CELL_FIELDS),
             write_csv(out / "distortion.csv", cals, CAL_FIELDS)]
    header = _header(run, command_line(run))
    for table in TABLES:
        md = table_markdown(recs, table, run.schemes)
        if md:
            path = out / f"{table}.md"
            path.write_text(f"# {TABLE_TITLES[table]}\n\n" + header + md.split("\n", 1)[1])
            files.append(path)
    parts = ["# Benchmark summary\n\n", header, "## Per table and scheme\n\n",
             summary_markdown(recs, run.schemes),
             "\n## Distortion of each embedding\n\n", distortion_markdown(cals)]
    fpfn = fpfn_markdown(run)
    if fpfn:
        parts += ["\n## False positives and false negatives against the threshold\n\n", fpfn]
    (out / "summary.md").write_text("".join(parts))
    files.append(out / "summary.md")
    (out / "distortion.md").write_text("# Distortion of each embedding\n\n" + header
                                       + distortion_markdown(cals))
    files.append(out / "distortion.md")
    if run.options.figures and run.figure_cells:
        from meshlab_filters.bench import figures  # matplotlib only when figures are drawn

        files += figures.write_figures(run, out)
    return files
