"""``meshmark demo``: the README's first command."""

from __future__ import annotations

import argparse

from meshlab_filters.cli.options import parse_seed


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="watermark the cow that pymeshlab ships, attack it, "
                                    "verify, and print a table")
    p.add_argument("--out", default=None, help="folder for the demo's files (default: temp)")
    p.add_argument("--seed", type=parse_seed, default=2009)
    p.set_defaults(func=cmd_demo)


def cmd_demo(args: argparse.Namespace) -> int:
    from meshlab_filters.demo import run_demo

    return run_demo(out=args.out, seed=args.seed)
