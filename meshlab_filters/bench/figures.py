"""Figures of a bench run (matplotlib, Agg): detector responses, FP/FN against the
threshold, robustness and distortion against the strength."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import NullFormatter  # noqa: E402

from meshlab_filters.bench.plan import level_text  # noqa: E402
from meshlab_filters.bench.run import BenchRun, fpfn_rates  # noqa: E402

THRESHOLD = 0.8


def detector_response(run: BenchRun, path: Path) -> Path | None:
    """Paper figs. 15–19: correlation with the true watermark at x = 250 among 499 others."""
    cells = [c for c in run.figure_cells.get("responses", [])
             if "responses" in run.cells.get(c, {})]
    if not cells:
        return None
    schemes = list(dict.fromkeys(c.scheme for c in cells))
    attacks = list(dict.fromkeys((c.attack, level_text(c.level)) for c in cells))
    fig, axes = plt.subplots(len(schemes), len(attacks), figsize=(3.2 * len(attacks),
                             2.6 * len(schemes)), squeeze=False, sharey=True)
    for c in cells:
        i, j = schemes.index(c.scheme), attacks.index((c.attack, level_text(c.level)))
        res = run.cells[c]
        resp = np.asarray(res["responses"], dtype=float)
        y = np.insert(resp, 249, res["correlation"])
        ax = axes[i, j]
        ax.plot(np.arange(1, len(y) + 1), y, lw=0.6, color="0.4")
        ax.plot([250], [res["correlation"]], "o", color="C3", ms=4)
        ax.axhline(THRESHOLD, ls=":", color="k", lw=0.8)
        ax.set_ylim(-1.05, 1.05)
        what = "no attack" if c.attack is None else f"{c.attack} {level_text(c.level)}"
        ax.set_title(f"{c.scheme}: {what}".replace(" –", ""), fontsize=8)
        ax.tick_params(labelsize=7)
    fig.suptitle(f"Detector response on {cells[0].model} (true watermark at x = 250)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fpfn_curve(run: BenchRun, path: Path) -> Path | None:
    """Paper fig. 14: false-positive and false-negative rates against the threshold."""

    true, wrong, none = fpfn_rates(run)
    if not len(true):
        return None
    neg = np.concatenate([wrong, none])
    t = np.linspace(-1, 1, 201)
    fig, ax = plt.subplots(figsize=(5, 3.4))
    ax.plot(t, [(true < x).mean() for x in t], label=f"false negatives ({len(true)} runs)")
    if len(neg):
        ax.plot(t, [(neg >= x).mean() for x in t],
                label=f"false positives ({len(none)} unmarked + {len(wrong)} wrong key)")
    ax.axvline(THRESHOLD, ls=":", color="k", lw=0.8)
    cell = run.figure_cells["fpfn"][0]
    ax.set_xlabel("threshold")
    ax.set_ylabel("rate")
    ax.set_title(f"{cell.model}, {cell.scheme}, noise {cell.level} % of d̄", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def strength_sweep(run: BenchRun, path: Path) -> Path | None:
    """Correlation after attacks, and MRMS, against the embedding strength."""
    cells = [c for c in run.figure_cells.get("sweep", [])
             if "correlation" in run.cells.get(c, {})]
    if not cells:
        return None
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.4))
    for scheme in dict.fromkeys(c.scheme for c in cells):
        mine = [c for c in cells if c.scheme == scheme]
        for k, (attack, level) in enumerate(dict.fromkeys((c.attack, level_text(c.level))
                                                          for c in mine)):
            cs = sorted((c for c in mine if (c.attack, level_text(c.level)) == (attack, level)),
                        key=lambda c: c.strength)
            x = [c.strength for c in cs]
            ax1.plot(x, [run.cells[c]["correlation"] for c in cs], "o-", ms=3,
                     ls=["-", "--", ":"][k % 3], label=f"{scheme}: {attack} {level}")
            if k == 0:
                ax2.plot(x, [run.cells[c].get("mrms", np.nan) for c in cs], "o-", ms=3,
                         label=scheme)
    ax1.axhline(THRESHOLD, ls=":", color="k", lw=0.8)
    for ax in (ax1, ax2):
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.yaxis.set_minor_formatter(NullFormatter())
    ax1.set_xlabel("strength (fraction of the bbox diagonal)")
    ax1.set_ylabel("correlation")
    ax1.legend(fontsize=6)
    ax2.set_yscale("log")
    ax2.yaxis.set_minor_formatter(NullFormatter())
    ax2.axhline(run.options.budget, ls=":", color="k", lw=0.8)
    ax2.set_xlabel("strength (fraction of the bbox diagonal)")
    ax2.set_ylabel("MRMS (% of diagonal)")
    ax2.legend(fontsize=7)
    fig.suptitle(f"Robustness and distortion against strength ({cells[0].model})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_figures(run: BenchRun, out: Path) -> list[Path]:
    """All figures of a run that have data; returns the written paths."""
    made = [detector_response(run, out / "detector_response.png"),
            fpfn_curve(run, out / "fpfn_threshold.png"),
            strength_sweep(run, out / "strength_sweep.png")]
    return [p for p in made if p is not None]
