"""What the benchmark runs: table rows (model × attack × level) and the figure cells.

A :class:`Row` is one line of a results table, independent of the scheme; the engine
turns each row into one :class:`~meshlab_filters.bench.engine.Cell` per scheme once the
schemes' strengths are calibrated.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from meshlab_filters.attacks import ALL_ATTACKS, ATTACK_LEVELS
from meshlab_filters.bench.models import (
    PAPER_LEVEL_FIXES,
    PAPER_TABLE2,
    PAPER_TABLE3,
    PAPER_TABLE4,
    PAPER_TABLE5,
    scaled_basis,
    split_model,
)

#: The paper's six comparison models (§4.3), by shared mesh stem.
BENCH_MODELS = ["camel", "elephant", "stanford-bunny", "cow", "rocker-arm", "hand_closed"]
#: ``--quick``: two small paper models.
QUICK_MODELS = ["cow", "elephant"]
#: The schemes compared (the adaptive variant is added when the core supports it);
#: ``meshmark-normal`` is meshmark without its tangential part, to show what it brings.
BENCH_SCHEMES = ["meshmark", "meshmark-normal", "paper", "cayre", "ohbuchi"]
QUICK_SCHEMES = ["meshmark", "paper"]
#: ``--quick``: one level of a few standard attacks.
QUICK_STANDARD: dict[str, list[Any]] = {
    "noise": [0.3], "smoothing": [10], "quantization": [8], "simplification": [50],
    "similarity": [None], "cropping": [30],
}
#: Table names, in report order.
TABLES = ["standard", "table2", "noise", "table4", "table5"]
#: Figure cells: attacks whose detector response is drawn (cow).
RESPONSE_ATTACKS: list[tuple[str | None, Any]] = [
    (None, None), ("noise", 0.5), ("umbrella_smoothing", 10), ("simplification", 70),
]
#: Strength sweep: multiples of the calibrated strength, and the attacks measured.
SWEEP_FACTORS = [0.25, 0.5, 1.0, 2.0, 4.0]
SWEEP_ATTACKS: list[tuple[str, Any]] = [("noise", 0.5), ("umbrella_smoothing", 10)]
#: False-positive / false-negative runs: uniform noise amplitude (% of d̄), paper §4.2.
FPFN_NOISE = 0.35


@dataclasses.dataclass(frozen=True)
class Row:
    """One table line: model id, attack, level (JSON data), and the paper's numbers."""

    table: str
    model: str
    attack: str | None
    level: Any
    paper: tuple[float, float, float] | None = None  # published proposed, [21], [6]
    note: str = ""

    def __post_init__(self) -> None:
        if isinstance(self.level, list):  # pair levels: hashable
            object.__setattr__(self, "level", tuple(self.level))


def json_level(level: Any) -> Any:
    """Levels as JSON data: tuples become lists."""
    return list(level) if isinstance(level, tuple) else level


def level_text(level: Any) -> str:
    """Short text of a level ("–" for none, "9,20" for a pair)."""
    if level is None:
        return "–"
    if isinstance(level, list | tuple):
        return ",".join(f"{x:g}" if isinstance(x, float) else str(x) for x in level)
    return f"{level:g}" if isinstance(level, float) else str(level)


def standard_rows(model: str, quick: bool) -> list[Row]:
    """SPEC §4 standard-benchmark attacks (Wang et al. 2010) at every level."""
    rows = []
    for name, levels in ATTACK_LEVELS.items():
        if ALL_ATTACKS[name].source != "benchmark":
            continue
        if quick:
            if name not in QUICK_STANDARD:
                continue
            levels = QUICK_STANDARD[name]
        rows += [Row("standard", model, name, json_level(lv)) for lv in levels]
    return rows


def paper_rows(model: str, m_vertices: int, quick: bool) -> list[Row]:
    """Rows of the paper's tables 2–5 for one model (none if the paper has no such model)."""
    stem, _ = split_model(model)
    rows: list[Row] = []
    t2 = PAPER_TABLE2.get(stem, [])
    t3 = PAPER_TABLE3.get(stem, [])
    t4 = PAPER_TABLE4.get(stem, [])
    if quick:
        t2, t3, t4 = t2[:1], t3[:1], t4[:1]
    rows += [Row("table2", model, "umbrella_smoothing", it, (a, b, c)) for it, a, b, c in t2]
    noise_levels = [0.3] if quick else list(ATTACK_LEVELS["noise"])
    rows += [Row("noise", model, "noise", lv, None, "uniform, % of d̄") for lv in noise_levels]
    rows += [Row("noise", model, "gaussian_noise", PAPER_LEVEL_FIXES.get((stem, s), s), (a, b, c),
                 "Gaussian σ/d̄ (paper table 3" + (f", printed {s:g})" if (stem, s)
                                                   in PAPER_LEVEL_FIXES else ")"))
             for s, a, b, c in t3]
    rows += [Row("table4", model, "spectral_compression", scaled_basis(r, stem, m_vertices),
                 (a, b, c), f"paper r = {r}") for r, a, b, c in t4]
    if stem in PAPER_TABLE5:
        rate, it, a, b, c = PAPER_TABLE5[stem]
        rows.append(Row("table5", model, "smooth_then_simplify", [it, rate], (a, b, c)))
    return rows
