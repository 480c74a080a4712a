"""The ``bench`` sub-command of the ``meshmark`` command line (SPEC §5).

    meshmark bench [--quick] [--models M,…] [--schemes S,…] [--attacks A,…]
                   [--tables T,…] [--budget MRMS] [--seed N] [--out DIR] [--cache DIR]
                   [--workers N] [--fp-runs N] [--no-figures] [--no-sweep] [--no-adaptive]
                   [--report-only]

Schemes × models × attacks × levels at an equal MRMS budget, cached per cell (a re-run
computes only what is missing or what a code change invalidated). Writes CSV, Markdown
and PNG under ``--out`` (default ``docs/results``); progress on stderr.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def _names(value: str) -> list[str]:
    names = [v.strip() for v in value.split(",") if v.strip()]
    if not names:
        raise argparse.ArgumentTypeError("expected a comma-separated list of names")
    return names


def _positive_float(value: str) -> float:
    try:
        x = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {value!r}") from None
    if not x > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {value!r}")
    return x


def _count(value: str) -> int:
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {value!r}") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {value!r}")
    return n


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``bench`` sub-command to the ``meshmark`` parser."""
    p = subparsers.add_parser(
        "bench", help="benchmark the schemes against the attacks at equal distortion",
        description="Schemes × models × attacks × levels at an equal MRMS budget; cached, "
                    "resumable; writes CSV/Markdown tables and PNG figures.")
    p.add_argument("--quick", action="store_true",
                   help="a few minutes: 2 small models, a few attacks, 2 schemes")
    p.add_argument("--models", type=_names, default=None,
                   help="shared mesh stems (e.g. cow,elephant); larger than 10,000 faces are "
                        "simplified to 10,000")
    p.add_argument("--schemes", type=_names, default=None,
                   help="meshmark,meshmark-normal,paper,cayre,ohbuchi,meshmark-adaptive")
    p.add_argument("--attacks", type=_names, default=None, help="only these attacks")
    p.add_argument("--tables", type=_names, default=None,
                   help="only these tables: standard,table2,noise,table4,table5")
    p.add_argument("--budget", type=_positive_float, default=0.02,
                   help="MRMS budget, %% of the bounding-box diagonal (default 0.02)")
    p.add_argument("--seed", type=_count, default=1, help="embedding seed (default 1)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default docs/results)")
    p.add_argument("--cache", type=Path, default=None, help="cache folder (default OUT/.cache)")
    p.add_argument("--workers", type=_count, default=2, help="worker processes (default 2)")
    p.add_argument("--fp-runs", type=_count, default=None,
                   help="noise runs for the FP/FN-against-threshold figure "
                        "(default 500, --quick 20)")
    p.add_argument("--no-figures", action="store_true", help="no figure cells, no PNG")
    p.add_argument("--no-sweep", action="store_true", help="no strength sweep")
    p.add_argument("--no-adaptive", action="store_true",
                   help="never add the meshmark-adaptive column")
    p.add_argument("--report-only", action="store_true",
                   help="write the tables from the cache only (e.g. while a run is going on)")
    p.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    """Run ``meshmark bench``; prints the written files and a one-line summary."""
    from meshlab_filters.bench.run import DEFAULT_OUT, BenchOptions
    from meshlab_filters.bench.suite import run_bench

    opts = BenchOptions(
        quick=args.quick, models=args.models, schemes=args.schemes, attacks=args.attacks,
        tables=args.tables, budget=args.budget, seed=args.seed, out=args.out or DEFAULT_OUT,
        cache=args.cache, workers=max(1, args.workers), figures=not args.no_figures,
        fp_runs=args.fp_runs, sweep=not args.no_sweep,
        adaptive=False if args.no_adaptive else None, report_only=args.report_only)
    run = run_bench(opts)
    for f in run.files:
        print(f)
    print(f"bench: {len(run.cells)} cells, {run.computed} computed now, "
          f"{run.elapsed:.0f} s; {run.adaptive_note}")
    return 0
