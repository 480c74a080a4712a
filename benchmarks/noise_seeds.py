"""Gaussian noise at the paper's table-3 levels over many noise seeds (the bench uses one).

    .venv/bin/python benchmarks/noise_seeds.py [--models cow,camel] [--seeds 10]
        [--schemes meshmark,meshmark-normal,paper,ohbuchi] [--budget 0.02]

Each scheme is embedded once per model at the common MRMS budget (as in ``meshmark
bench``: models over 10,000 faces simplified first, embedding seed 1), then the
watermarked mesh gets Gaussian noise at each of the model's table-3 levels with noise
seeds 0…N−1. Prints a Markdown table: total bit errors over the seeds, mean
correlation, and how many reads are present (≥ 0.8). One noise draw decides a single
bench cell, and at these levels the bit-error count varies by a few bits between draws.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

import meshmark
from meshlab_filters.attacks import run_attack
from meshlab_filters.bench.engine import scheme_options
from meshlab_filters.bench.models import PAPER_LEVEL_FIXES, PAPER_TABLE3, capped_model, load_model
from meshlab_filters.budget import embed_within_budget


def _names(value: str) -> list[str]:
    return [v.strip() for v in value.split(",") if v.strip()]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--models", type=_names, default=["cow", "camel", "elephant"])
    p.add_argument("--schemes", type=_names,
                   default=["meshmark", "meshmark-normal", "paper", "ohbuchi"])
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--budget", type=float, default=0.02)
    args = p.parse_args(argv)
    print("| model | σ/d̄ | scheme | bit errors (sum) | mean corr | present |")
    print("|---|---|---|---|---|---|")
    for stem in args.models:
        V, F = load_model(capped_model(stem))
        levels = [PAPER_LEVEL_FIXES.get((stem, s), s) for s, *_ in PAPER_TABLE3[stem]]
        for scheme in args.schemes:
            V_w, key, _ = embed_within_budget(V, F, args.budget, seed=1,
                                              **scheme_options(scheme))
            for level in levels:
                reads = [meshmark.verify(V, F, *run_attack("gaussian_noise", V_w, F, level,
                                                           seed=s), key)
                         for s in range(args.seeds)]
                print(f"| {stem} | {level:g} | {scheme} | {sum(r.bit_errors for r in reads)} | "
                      f"{np.mean([r.correlation for r in reads]):.3f} | "
                      f"{sum(r.present for r in reads)}/{len(reads)} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
