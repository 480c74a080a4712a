"""The data of a bench run: its options, what it produced, and derived views of it that
both the tables (``report``) and the figures (``figures``) use."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from meshlab_filters.bench import plan
from meshlab_filters.bench.engine import Cell
from meshlab_filters.bench.models import split_model

#: Default output folder: ``docs/results`` of the project.
DEFAULT_OUT = Path(__file__).resolve().parents[2] / "docs" / "results"


@dataclasses.dataclass
class BenchOptions:
    """Everything a bench run depends on (the command-line options)."""

    quick: bool = False
    models: list[str] | None = None
    schemes: list[str] | None = None
    attacks: list[str] | None = None
    tables: list[str] | None = None
    budget: float = 0.02
    seed: int = 1
    attack_seed: int = 0
    out: Path = DEFAULT_OUT
    cache: Path | None = None
    workers: int = 2
    figures: bool = True
    fp_runs: int | None = None
    sweep: bool = True
    adaptive: bool | None = None  # None: add the adaptive column if the core supports it
    report_only: bool = False  # write the tables from the cache, compute nothing


@dataclasses.dataclass
class BenchRun:
    """What a run produced: specs, results, the calibrations, counts and timing."""

    options: BenchOptions
    version: str
    schemes: list[str]
    models: list[str]
    rows: list[plan.Row]
    calibrations: dict[tuple[str, str], dict[str, Any]]
    cells: dict[Cell, dict[str, Any]]
    row_cells: dict[tuple[plan.Row, str], Cell]
    figure_cells: dict[str, list[Cell]]
    computed: int
    elapsed: float
    adaptive_note: str
    files: list[Path] = dataclasses.field(default_factory=list)



def model_label(model: str) -> str:
    """``camel@10000`` -> ``camel (10k faces)``."""
    stem, faces = split_model(model)
    return stem if faces is None else f"{stem} ({faces // 1000}k faces)"


def fpfn_rates(run: BenchRun) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(true correlations, wrong-key correlations, unwatermarked correlations) of the
    FP/FN runs."""
    cells = run.figure_cells.get("fpfn", [])
    true, wrong, none = [], [], []
    for c in cells:
        res = run.cells.get(c, {})
        if "correlation" not in res:
            continue
        if c.mark == "true":
            true.append(res["correlation"])
            if "wrong_correlation" in res:
                wrong.append(res["wrong_correlation"])
        else:
            none.append(res["correlation"])
    return np.array(true), np.array(wrong), np.array(none)
