"""The report of a batch: ``<prefix>.csv`` and ``<prefix>.jsonl``, one row per item.

Rows are spooled to anonymous temporary files (bounded memory, however large the
catalogue; nothing to clean up after a kill) and written at the end through
:class:`meshmark.files.FileSet`, both files or neither: a report file on disk is always a
complete report (of this run, or of the previous one after a kill). A report replaces
the one of a previous run (it is the batch's own output, like a log).
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import IO, Any

from meshmark.errors import MeshmarkError
from meshmark.files import FileSet, check_target

REPORT_STEM = "report"

REPORT_COLUMNS = (
    "item", "status", "present", "false_alarm_probability", "statistic", "decision_rule",
    "correlation", "false_positive_probability", "message", "original", "error", "vertices",
    "bits", "scheme", "output", "key", "registered", "candidates", "untried", "worker",
    "read_s", "parse_s", "embed_s", "describe_s", "identify_s", "compute_s", "write_s",
    "total_s", "cpu_s",
)
"""Columns of the CSV report (the JSON-lines report has every field of a row)."""


def _csv_value(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


class Report:
    """The CSV and JSON-lines report at ``prefix`` (``.csv``/``.jsonl`` appended)."""

    def __init__(self, prefix: Path) -> None:
        self.csv_path, self.jsonl_path = self.check(prefix)
        self._csv: IO[str] = tempfile.TemporaryFile("w+", newline="", encoding="utf-8")
        self._jsonl: IO[str] = tempfile.TemporaryFile("w+", encoding="utf-8")
        self._writer = csv.DictWriter(self._csv, fieldnames=REPORT_COLUMNS,
                                      extrasaction="ignore")
        self._writer.writeheader()

    @staticmethod
    def check(prefix: Path) -> tuple[Path, Path]:
        """The two report paths of ``prefix``; :class:`MeshmarkError` before any work when
        one cannot be written (a missing folder, a directory in the way)."""
        paths = prefix.with_name(prefix.name + ".csv"), prefix.with_name(prefix.name + ".jsonl")
        for p in paths:
            try:
                check_target(p, force=True)
            except MeshmarkError as exc:
                raise MeshmarkError(f"cannot write the report: {exc}") from None
        return paths

    def write(self, row: dict[str, Any]) -> None:
        """Add one row (a JSON-safe dict)."""
        self._writer.writerow({k: _csv_value(row.get(k)) for k in REPORT_COLUMNS})
        self._jsonl.write(json.dumps(row) + "\n")

    def close(self) -> None:
        """Write both report files (all or nothing) and drop the spools."""
        try:
            with FileSet(force=True) as files:
                for spool, path in ((self._csv, self.csv_path),
                                    (self._jsonl, self.jsonl_path)):
                    files.add(path, lambda tmp, spool=spool: _copy(spool, tmp))
                files.commit()
        finally:
            self._csv.close()
            self._jsonl.close()


def _copy(spool: IO[str], target: Path) -> None:
    spool.flush()
    spool.seek(0)
    with open(target, "w", newline="", encoding="utf-8") as out:
        shutil.copyfileobj(spool, out)


def report_prefix(value: str | None, default_dir: Path | None) -> Path | None:
    """Where ``--report`` puts the report: an existing folder (or a value ending in ``/``)
    holds ``report.csv``/``report.jsonl``; anything else is a prefix (``runs/crawl`` ->
    ``runs/crawl.csv``, ``runs/crawl.jsonl``; a ``.csv``/``.jsonl`` suffix is dropped)."""
    if value is None:
        return None if default_dir is None else default_dir / REPORT_STEM
    p = Path(value).expanduser()
    if value.endswith(("/", os.sep)) or p.is_dir():
        p.mkdir(parents=True, exist_ok=True)
        return p / REPORT_STEM
    if p.suffix.lower() in (".csv", ".jsonl"):
        p = p.with_suffix("")
    return p
