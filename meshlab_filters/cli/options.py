"""What the sub-commands share: argparse value types and the progress display."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any


class Progress:
    """A one-line progress display on stderr, shown only on a terminal."""

    def __init__(self, label: str, enabled: bool | None = None) -> None:
        self.label = label
        self.enabled = sys.stderr.isatty() if enabled is None else enabled

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        width = 30
        filled = int(width * done / max(total, 1))
        sys.stderr.write(f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] "
                         f"{done}/{total} sub-meshes")
        if done >= total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def parse_seed(value: str) -> int:
    """argparse type of every --seed: an integer in [0, 2**63)."""
    try:
        seed = int(value, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"seed must be an integer, got {value!r}") from None
    if not 0 <= seed < 2**63:
        raise argparse.ArgumentTypeError("seed must be in [0, 2**63)")
    return seed


def positive(kind: Callable[[str], Any], *, zero: bool = False) -> Callable[[str], Any]:
    """argparse type: a number > 0 (or ≥ 0 with ``zero``), finite."""
    def parse(value: str) -> Any:
        try:
            x = kind(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {value!r}") from None
        if not (x >= 0 if zero else x > 0) or x == float("inf"):
            wanted = "a number >= 0" if zero else "a positive number"
            raise argparse.ArgumentTypeError(f"expected {wanted}, got {value!r}")
        return x

    return parse
