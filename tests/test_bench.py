"""``meshmark bench``: a small quick run writes its tables; a cached re-run computes nothing."""

from __future__ import annotations

import csv
import json
import time

import pytest

from meshlab_filters.bench.engine import Cell, ResultCache, code_version, spec_key
from meshlab_filters.bench.models import paper_vertices_for, scaled_basis
from meshlab_filters.bench.plan import paper_rows, standard_rows
from meshlab_filters.cli import main

from .conftest import shared_mesh

QUICK = ["bench", "--quick", "--models", "cow", "--schemes", "meshmark,paper",
         "--attacks", "noise,umbrella_smoothing,simplification", "--fp-runs", "2",
         "--no-sweep"]


def _run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, float]:
    t0 = time.monotonic()
    code = main(args)
    return code, capsys.readouterr().out, time.monotonic() - t0


def test_quick_bench_writes_tables_and_cached_rerun_computes_nothing(tmp_path, capsys):
    shared_mesh("cow.obj")
    out = tmp_path / "results"
    code, text, first = _run([*QUICK, "--out", str(out)], capsys)
    assert code == 0
    for name in ("bench_cells.csv", "distortion.csv", "standard.md", "table2.md", "noise.md",
                 "summary.md", "distortion.md", "detector_response.png", "fpfn_threshold.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name

    with (out / "bench_cells.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    got = {(r["table"], r["attack"], r["level"], r["scheme"]) for r in rows}
    for scheme in ("meshmark", "paper"):
        assert ("standard", "noise", "0.3", scheme) in got
        assert ("standard", "simplification", "50", scheme) in got
        assert ("table2", "umbrella_smoothing", "10", scheme) in got  # paper's cow level
    assert all(r["correlation"] and -1.0 <= float(r["correlation"]) <= 1.0 for r in rows)
    assert all(r["paper_proposed"] == "1.0" for r in rows if r["table"] == "table2")

    with (out / "distortion.csv").open() as fh:
        cal = list(csv.DictReader(fh))
    assert {r["scheme"] for r in cal} == {"meshmark", "paper"}
    assert all(0.018 <= float(r["mrms"]) <= 0.02 for r in cal)  # the equal budget
    assert all(float(r["msdm2"]) > 0 and float(r["D"]) > 0 for r in cal)

    # both verdicts: the calibrated one in every cell and row, the paper's beside it
    assert all(r["present"] in ("True", "False") and r["present_paper"] in ("True", "False")
               and r["statistic"] for r in rows)
    noise = [r for r in rows if r["table"] == "standard" and r["attack"] == "noise"
             and r["level"] == "0.3" and r["scheme"] == "meshmark"]
    assert noise and noise[0]["present"] == "True" and float(noise[0]["statistic"]) > 5.26
    summary = (out / "summary.md").read_text()
    assert "| detected (calibrated) | detected (≥ 0.8) |" in summary
    standard = (out / "standard.md").read_text()
    assert "| attack | level | meshmark | paper |" in standard
    assert "| noise | 0.3 |" in standard
    assert "●" in standard and "calibrated verdict" in standard
    assert "published proposed" in (out / "table2.md").read_text()
    assert "computed now" in text

    code, text, second = _run([*QUICK, "--out", str(out)], capsys)
    assert code == 0
    assert ", 0 computed now" in text
    assert second < first / 2


def test_cache_key_changes_with_spec_and_code_version():
    cell = Cell("meshmark", "cow", "noise", 0.3, 0.0007)
    version = code_version()
    assert spec_key(cell, version) == spec_key(Cell("meshmark", "cow", "noise", 0.3, 0.0007),
                                               version)
    assert spec_key(cell, version) != spec_key(cell, version + "x")
    assert spec_key(cell, version) != spec_key(Cell("meshmark", "cow", "noise", 0.3, 0.0008),
                                               version)
    assert spec_key(cell, version) != spec_key(Cell("paper", "cow", "noise", 0.3, 0.0007),
                                               version)


def test_result_cache_survives_a_line_cut_short(tmp_path):
    path = tmp_path / "cells.jsonl"
    cache = ResultCache(path)
    cache.put("a", {"x": 1}, {"correlation": 1.0})
    with path.open("a") as fh:
        fh.write(json.dumps({"key": "b", "spec": {}, "result": {}})[:12])
    again = ResultCache(path)
    assert again.get("a") == {"correlation": 1.0}
    assert again.get("b") is None


def test_compression_basis_counts_scale_with_vertex_count():
    assert scaled_basis(300, "camel", 4001) == 300
    assert scaled_basis(300, "camel", 8002) == 600
    # the bunny was simplified to 10,000 faces before compression: 20,100 V -> ~5,025 V
    assert paper_vertices_for("stanford-bunny") == 5025
    assert scaled_basis(800, "stanford-bunny", 5025) == 800


def test_plan_lists_every_standard_level_and_the_papers_rows():
    rows = standard_rows("cow", quick=False)
    assert sum(r.attack == "simplification" for r in rows) == 6
    assert sum(r.attack == "quantization" for r in rows) == 5
    paper = paper_rows("cow", 2903, quick=False)
    assert [r.level for r in paper if r.table == "table2"] == [10, 15, 18]
    assert [r.level for r in paper if r.table == "table4"] == [500, 400, 300]
    assert [r.level for r in paper if r.table == "table5"] == [(9, 20)]
    assert paper_rows("fandisk", 6475, quick=False)[0].table == "noise"  # no paper numbers


def test_scheme_labels_map_to_embed_options_that_the_core_accepts(cow):
    import meshmark
    from meshlab_filters.bench.engine import ADAPTIVE, NORMAL_ONLY, scheme_options
    from meshlab_filters.bench.plan import BENCH_SCHEMES

    assert scheme_options(NORMAL_ONLY) == {"scheme": "meshmark", "tangent": 0.0}
    assert scheme_options(ADAPTIVE) == {"scheme": "meshmark", "adaptive": True}
    V, F = cow
    gains = {}
    for label in [*BENCH_SCHEMES, ADAPTIVE]:
        _, key = meshmark.embed(V, F, seed=2, **scheme_options(label))
        gains[label] = key.tangent
    assert gains["meshmark"] > 0 and gains[ADAPTIVE] > 0
    assert gains[NORMAL_ONLY] == gains["paper"] == gains["cayre"] == gains["ohbuchi"] == 0
