"""The journal of ``batch embed`` and the lock of its output folder.

``OUT/.meshmark-batch.jsonl`` is append-only, one JSON object a line, fsync'ed per line.
It is the one file of a batch that is not written through :class:`meshmark.files.FileSet`:
it is appended to, never replaced, and a line torn by a kill is ignored on reading, so
every line that was appended before a crash is kept.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from meshmark.errors import MeshmarkError

JOURNAL_NAME = ".meshmark-batch.jsonl"
LOCK_NAME = ".meshmark-batch.lock"


class Journal:
    """Append-only JSON-lines journal of a batch's output folder.

    Every :meth:`append` writes one line and fsyncs it, so a line that was appended
    survives a crash; a line torn by a kill is ignored on reading (and the next append
    starts on a fresh line).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fh: Any = None

    def read(self) -> tuple[dict[str, dict[str, Any]], set[str]]:
        """``(done, begun)``: the last ``done`` record per item, and the items with a
        ``begin`` line (outputs of those may be on disk and are ours to replace)."""
        done: dict[str, dict[str, Any]] = {}
        begun: set[str] = set()
        if not self.path.exists():
            return done, begun
        with open(self.path, "rb") as fh:
            for raw in fh:
                try:
                    rec = json.loads(raw)
                except ValueError:
                    continue  # torn by a kill
                if not isinstance(rec, dict) or not isinstance(rec.get("item"), str):
                    continue
                item = rec["item"]
                begun.add(item)
                if rec.get("event") == "done":
                    done[item] = rec
                elif rec.get("event") == "begin":
                    done.pop(item, None)  # being redone: the old outputs go away
        return done, begun

    def append(self, record: dict[str, Any]) -> None:
        """Append one record as a JSON line and fsync it."""
        if self._fh is None:
            torn = False
            if self.path.exists() and self.path.stat().st_size:
                with open(self.path, "rb") as fh:
                    fh.seek(-1, os.SEEK_END)
                    torn = fh.read(1) != b"\n"
            self._fh = open(self.path, "ab")  # noqa: SIM115 - kept open for the batch
            if torn:
                self._fh.write(b"\n")
        self._fh.write(json.dumps(record, separators=(",", ":")).encode() + b"\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


@contextmanager
def exclusive(path: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``path`` (created if needed): two batches writing into one
    folder would interleave their journals and reports. Released when the process ends,
    also after a kill. No-op where ``fcntl`` does not exist (Windows)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover
        yield
        return
    with open(path, "a+b") as fh:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise MeshmarkError(f"another batch is writing into {path.parent}; wait for it "
                                "to finish") from None
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
