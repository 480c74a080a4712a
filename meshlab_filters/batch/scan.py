"""``meshmark batch scan`` and ``batch verify``: the client side. Nothing but the report is
written; the registry is opened read-only.

A scan runs in two stages per suspect: a worker computes its descriptor
(:func:`~meshlab_filters.batch.workers.describe_item`), the client ranks the registry by
it and ships the candidates — every entry within the re-rank ratio of the best, at least
the nearest five (:func:`meshmark.registry.identify.candidate_count`) — with their keys
and stored originals to a worker, which verifies them exactly as ``verify SUSPECT
--registry`` does (:func:`~meshlab_filters.batch.workers.scan_item`).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from meshlab_filters.batch.report import Report
from meshlab_filters.batch.run import Progress, Task, run
from meshlab_filters.batch.sources import (
    Source,
    manifest_path,
    read_input,
    read_verify_manifest,
)
from meshlab_filters.batch.workers import (
    FAILED,
    OK,
    SKIPPED,
    describe_item,
    one_line,
    scan_item,
    verify_item,
)
from meshmark import defaults
from meshmark.errors import MeshmarkError
from meshmark.registry.identify import MAX_CANDIDATES


def _probability(row: dict[str, Any]) -> str:
    """The false-alarm probability as text; below float range, from its log10."""
    p = row.get("false_alarm_probability")
    if p is None:
        return "n/a"
    if p > 0 or row.get("log10_false_alarm") is None:
        return f"{p:.3g}"
    return f"10^{row['log10_false_alarm']:.1f}"


@dataclass
class ReadBatch:
    """``batch scan`` and ``batch verify``.

    ``threshold``: the paper's rule (present ⇔ bit correlation ≥ threshold) when given;
    otherwise the calibrated verdict, present ⇔ false-alarm probability ≤
    ``max_false_positive`` (``meshmark.verify``'s two rules).
    """

    report_prefix: Path | None
    max_false_positive: float = defaults.DEFAULT_MAX_FALSE_POSITIVE
    threshold: float | None = None
    json_lines: bool = False
    quiet: bool = False
    emit: Callable[[str], None] = print
    counts: dict[str, int] = field(default_factory=lambda: {OK: 0, FAILED: 0, SKIPPED: 0})

    @property
    def rule(self) -> dict[str, Any]:
        """The decision rule a worker binds to ``meshmark.verify``."""
        return {"threshold": self.threshold, "max_false_positive": self.max_false_positive}

    def _open(self, total: int, label: str) -> tuple[Report | None, Progress]:
        report = Report(self.report_prefix) if self.report_prefix is not None else None
        return report, Progress(total, label, self.quiet)

    def _row(self, row: dict[str, Any], report: Report | None, progress: Progress) -> None:
        for k in ("present", "original", "error"):  # SPEC §5: in every row, failed ones too
            row.setdefault(k, None)
        self.counts[row["status"]] += 1
        if report is not None:
            report.write(row)
        progress.update(row["status"])
        if self.json_lines:
            self.emit(json.dumps(row))
        elif row["status"] == FAILED:
            self.emit(f"{row['item']}: failed: {row.get('error')}")
        elif row.get("correlation") is None:  # no verdict was read (scan: no match)
            self.emit(f"{row['item']}: absent ({row.get('reason') or 'no verdict'})")
        else:
            verdict = "PRESENT" if row.get("present") else "absent"
            line = f"{row['item']}: {verdict} ("
            if row.get("decision_rule"):
                line += (f"false-alarm probability {_probability(row)}, statistic "
                         f"{row['statistic']:.2f}, rule: {row['decision_rule']}; ")
            line += f"correlation {row['correlation']:.4f})"
            if row.get("original"):
                line += f", original: {row['original']}"
            self.emit(line)

    def _drain(self, early: list[dict[str, Any]], report: Report | None,
               progress: Progress) -> None:
        while early:
            self._row(early.pop(0), report, progress)

    def _run(self, client: Any, tasks: Iterator[Task],
             handle: Callable[[Task, dict[str, Any]], Task | None],
             early: list[dict[str, Any]], report: Report | None, progress: Progress) -> int:
        """Run ``tasks`` on ``client`` through ``handle``, then the rows that failed before
        reaching a worker; always close the progress display and the report. Returns the
        exit code: 0 when every item was processed, 2 when any failed."""
        try:
            run(client, tasks, handle)
            self._drain(early, report, progress)
        finally:
            progress.close()
            if report is not None:
                report.close()
        return 2 if self.counts[FAILED] else 0

    # ---------------------------------------------------------------- scan
    def scan(self, client: Any, suspects: Sequence[Source], registry: str | None,
             max_candidates: int = MAX_CANDIDATES) -> int:
        """Identify and verify every suspect against the registry (see :func:`scan_item`);
        returns the exit code (0 every suspect processed, 2 any failed)."""
        from meshmark.registry import Registry, RegistryError

        with Registry(registry, mode="read") as reg:
            if len(reg) == 0:
                raise RegistryError(f"registry {reg.root} has no entries")
            report, progress = self._open(len(suspects), "scan")
            early: list[dict[str, Any]] = []

            def tasks() -> Iterator[Task]:
                for s in suspects:
                    t0 = time.perf_counter()
                    try:
                        data = read_input(s.path)
                    except (OSError, MeshmarkError) as exc:
                        early.append({"item": s.name, "input": str(s.path), "status": FAILED,
                                      "error": one_line(exc)})
                        continue
                    yield Task(describe_item, {"item": s.name, "data": data},
                               context={"source": s, "data": data,
                                        "read_s": time.perf_counter() - t0})

            def handle(task: Task, result: dict[str, Any]) -> Task | None:
                ctx = task.context
                src: Source = ctx["source"]
                self._drain(early, report, progress)
                if task.fn is describe_item and result["status"] == OK:
                    t0 = time.perf_counter()
                    try:
                        work = _candidates(reg, result["descriptor"])
                    except (OSError, MeshmarkError) as exc:
                        result = {"item": src.name, "status": FAILED,
                                  "error": f"cannot identify: {one_line(exc)}"}
                    else:
                        work.update(item=src.name, data=ctx["data"], rule=self.rule,
                                    max_candidates=max_candidates)
                        return Task(scan_item, work,
                                    context={"source": src, "first": result,
                                             "read_s": ctx["read_s"],
                                             "identify_s": time.perf_counter() - t0})
                result.pop("descriptor", None)
                result["item"] = src.name
                result["input"] = str(src.path)
                result["read_s"] = ctx["read_s"]
                if task.fn is scan_item:
                    first = ctx["first"]
                    for k in ("parse_s", "total_s"):
                        if first.get(k) is not None and result.get(k) is not None:
                            result[k] = result[k] + first[k]
                    result["describe_s"] = first.get("describe_s")
                    result["identify_s"] = ctx["identify_s"]
                self._row(result, report, progress)
                return None

            return self._run(client, tasks(), handle, early, report, progress)

    # ---------------------------------------------------------------- verify
    def verify(self, client: Any, manifest: Path,
               rows: list[dict[str, str]] | None = None) -> int:
        """Verify every (original, suspect, key) row of ``manifest`` (``rows``: from
        :func:`read_verify_manifest`, if already read); returns the exit code."""
        rows = rows if rows is not None else read_verify_manifest(manifest)
        report, progress = self._open(len(rows), "verify")
        early: list[dict[str, Any]] = []
        seen: dict[str, int] = {}

        def tasks() -> Iterator[Task]:
            for r in rows:
                item = r["suspect"]
                seen[item] = seen.get(item, 0) + 1
                if seen[item] > 1:  # the same suspect against another original/key
                    item = f"{item}#{seen[item]}"
                paths = {c: manifest_path(manifest, r[c]) for c in ("original", "suspect",
                                                                    "key")}
                t0 = time.perf_counter()
                try:
                    data = {c: read_input(p) for c, p in paths.items()}
                    key_text = data["key"].decode("utf-8")
                except (OSError, MeshmarkError, UnicodeDecodeError) as exc:
                    early.append({"item": item, "status": FAILED, "error": one_line(exc)})
                    continue
                yield Task(verify_item, {"item": item, "original": paths["original"].name,
                                         "suspect": paths["suspect"].name,
                                         "original_data": data["original"],
                                         "suspect_data": data["suspect"], "key": key_text,
                                         "rule": self.rule},
                           context={"read_s": time.perf_counter() - t0,
                                    "original": str(paths["original"])})

        def handle(task: Task, result: dict[str, Any]) -> None:
            self._drain(early, report, progress)
            result["read_s"] = task.context["read_s"]
            result["original"] = task.context["original"]
            self._row(result, report, progress)

        return self._run(client, tasks(), handle, early, report, progress)


def _candidates(reg: Any, descriptor: Any) -> dict[str, Any]:
    """The ``scan_item`` work of one suspect's descriptor: its candidates' entries,
    distances and keys, and the bytes of their stored originals (one copy per file; a
    stored original that cannot be read is left out, and the worker's
    ``verify_candidates`` records it as missing)."""
    from meshmark.registry.descriptors import DESCRIPTOR_VERSION
    from meshmark.registry.identify import candidate_count, registry_distance

    ids, d = reg.ranking(descriptor, descriptor_version=DESCRIPTOR_VERSION,
                         distance=registry_distance)
    n = candidate_count(d)
    entries = [reg.get(int(i)) for i in ids[:n]]
    originals: dict[str, bytes] = {}
    for e in entries:
        if e.sha256 not in originals:
            try:
                originals[e.sha256] = read_input(e.object_path)
            except (OSError, MeshmarkError):
                pass
    return {"entries": [e.to_dict() for e in entries], "distances": [float(x) for x in d[:n]],
            "keys": [reg.key_json(e.id) for e in entries], "originals": originals}
