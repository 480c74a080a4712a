"""The embed use case, written once for every front end (command line, pymeshlab filters,
Blender): check the targets → prepare → choose the strength → apply → write the outputs
and the key, all or nothing → the front end's last step.

The front ends pass in what is theirs: how to write their mesh (``Output``), how to
measure a distortion budget (``budget``, pymeshlab's MRMS on the MeshLab side), and a
last step (``after``: register the original, add a layer, move the Blender object's
vertices). A failure anywhere — the last step included — leaves none of the files.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .defaults import DEFAULT_STRENGTH
from .errors import FileError
from .files import FileSet, Writer
from .key import Key
from .watermark import PreparedMark, Progress, prepare_mark


@dataclass(frozen=True)
class Output:
    """A file the embedding writes besides the key: ``writer(V_w)`` returns its writer
    (``meshmark.files.Writer``), e.g. ``formats.mesh_writer_like(loaded, V_w, path)``."""

    path: Path
    writer: Callable[[np.ndarray], Writer]


@dataclass
class EmbedOutcome:
    """What ``embed_and_save`` did: the marked positions, the key, the files written
    (outputs first, the key last) and the distortion the budget measured (or None)."""

    V_w: np.ndarray
    key: Key
    files: list[Path] = field(default_factory=list)
    distortion: float | None = None
    after: Any = None


Budget = Callable[[PreparedMark], tuple[float, float]]
"""Chooses the strength of a prepared mark: returns (strength, measured distortion)."""


def embed_and_save(V: np.ndarray, F: np.ndarray, *, key_path: str | os.PathLike,
                   outputs: Sequence[Output] = (), strength: float | None = None,
                   budget: Budget | None = None, force: bool = False,
                   protect: Iterable[str | os.PathLike] = (),
                   after: Callable[[EmbedOutcome], Any] | None = None,
                   progress: Progress | None = None, **options: Any) -> EmbedOutcome:
    """Watermark (V (m, 3), F (t, 3)), write ``outputs`` and the key, all or nothing.

    Args:
        key_path: where the key goes (written after the outputs, renamed last).
        outputs: the other files to write from the marked positions.
        strength: relative strength (default ``DEFAULT_STRENGTH``); or
        budget: chooses it on the prepared mark (``embed --max-mrms``).
        force: replace existing targets; without it an existing file is an error, and
            the files in ``protect`` (the inputs) are never replaced.
        after: last step, given the outcome once the files exist; if it raises, the
            files are removed again and the error propagates.
        options: the rest of :func:`meshmark.embed`'s arguments (seed, bits, message, ...).

    Raises:
        FileError before any computation when a target cannot be written; the core's
        errors (MeshError, PayloadError, ParameterError, ...) otherwise.
    """
    if strength is not None and budget is not None:
        raise FileError("give a strength or a distortion budget, not both")
    files = FileSet(force=force, protect=protect)
    targets = [o.path for o in outputs] + [Path(key_path)]
    for path in targets:  # fail before the eigen-solves
        files.check(path)
    if len({os.path.abspath(p) for p in targets}) < len(targets):
        raise FileError("the output files and the key must be different files")
    prepared = prepare_mark(V, F, progress=progress, **options)
    distortion = None
    if budget is not None:
        strength, distortion = budget(prepared)
    V_w, key = prepared.apply(DEFAULT_STRENGTH if strength is None else strength)
    with files:
        for out in outputs:
            files.add(out.path, out.writer(V_w))
        files.add_bytes(key_path, key.to_json())
        outcome = EmbedOutcome(V_w, key, files.commit(), distortion)
        if after is not None:
            outcome.after = after(outcome)
    return outcome
