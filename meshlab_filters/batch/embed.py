"""``meshmark batch embed``: the client side — planning, resuming, and writing the outputs.

Per finished item the client appends a ``begin`` line to the journal, writes the marked
mesh and then its key through one :class:`meshmark.files.FileSet` (each complete under a
temporary name, then renamed in that order: never a key without its mesh), registers the
original (inside the same block: a failed registration removes both files again), and
appends a ``done`` line last, with the input's SHA-256 and the outputs'. A rerun skips an
item whose ``done`` line matches the input's current hash and the batch's options and
whose outputs are intact; anything else is redone, its leftovers (temporary files, a key
from an interrupted run and its registry entry) removed first. A kill at any point
therefore leaves complete items plus leftovers of at most the items in flight, which the
rerun replaces. An old key is removed before a new mesh replaces its mesh, so a key never
sits next to a mesh it does not belong to.
"""

from __future__ import annotations

import hashlib
import json
import secrets
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from meshlab_filters.batch.journal import JOURNAL_NAME, LOCK_NAME, Journal, exclusive
from meshlab_filters.batch.report import REPORT_STEM, Report
from meshlab_filters.batch.run import Progress, Task, run
from meshlab_filters.batch.sources import Source, check_names, key_name, read_input
from meshlab_filters.batch.workers import FAILED, OK, SKIPPED, embed_item, one_line
from meshmark import defaults
from meshmark.errors import MeshmarkError
from meshmark.files import JOURNAL_SUFFIX, FileSet, clean_leftovers


@dataclass(frozen=True)
class EmbedOptions:
    """``meshmark.embed`` keyword arguments of a batch; ``seed=None``: a random secret per
    item (``secrets.randbits(63)``), recorded only in the item's key."""

    bits: int = defaults.DEFAULT_BITS
    message: str | None = None
    strength: float = defaults.DEFAULT_STRENGTH
    patch_size: int = defaults.DEFAULT_PATCH_SIZE
    band: float = defaults.DEFAULT_BAND
    scheme: str = defaults.DEFAULT_SCHEME
    adaptive: bool | None = None
    tangent: float | None = None
    seed: int | None = None

    def kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :func:`meshmark.embed` but the seed."""
        return dict(bits=self.bits, message=self.message, strength=self.strength,
                    patch_size=self.patch_size, band=self.band, scheme=self.scheme,
                    adaptive=self.adaptive, tangent=self.tangent)

    def fingerprint(self) -> dict[str, Any]:
        """What the journal compares on a rerun (a given seed counts, a random one not)."""
        fp = self.kwargs()
        if self.seed is not None:
            fp["seed_sha256"] = hashlib.sha256(str(self.seed).encode()).hexdigest()
        return fp


Plan = tuple[list[tuple[Source, str | None]], list[dict[str, Any]]]
"""(work: items with their input's SHA-256 or ``None`` if unreadable, skipped rows)."""


@dataclass
class EmbedBatch:
    """``meshmark batch embed``: see the module docstring for the guarantees."""

    items: list[Source]
    out: Path
    options: EmbedOptions
    register: bool = False
    registry: str | None = None
    force: bool = False
    json_lines: bool = False
    quiet: bool = False
    emit: Callable[[str], None] = print
    counts: dict[str, int] = field(default_factory=lambda: {OK: 0, FAILED: 0, SKIPPED: 0})

    # ---------------------------------------------------------------- planning
    def _paths(self, it: Source) -> tuple[Path, Path]:
        return self.out / it.name, self.out / key_name(it.name)

    def plan(self) -> Plan:
        """Split the items into work and skipped rows, before anything is written.

        Raises :class:`MeshmarkError` when a target file exists that no run of this batch
        wrote (unless ``force``), or when a completed item was embedded with other
        options (unless ``force``).
        """
        from meshmark.files import file_sha256

        check_names(self.items)
        done, begun = Journal(self.out / JOURNAL_NAME).read()
        todo: list[tuple[Source, str | None]] = []
        skipped: list[dict[str, Any]] = []
        other_options = []
        for it in self.items:
            try:
                sha = file_sha256(it.path) if it.path.is_file() else None
            except OSError:
                sha = None
            mesh_p, key_p = self._paths(it)
            rec = done.get(it.name)
            if (rec is not None and sha is not None and rec.get("input_sha256") == sha
                    and not self.force):
                if rec.get("options") != self.options.fingerprint():
                    other_options.append(it.name)
                    continue
                if (self._intact(rec, mesh_p, key_p)
                        and (rec.get("registered") is not None or not self.register)):
                    row = dict(rec.get("row") or {})
                    row.update(item=it.name, status=SKIPPED, error=None)
                    skipped.append(row)
                    continue
            if it.name not in begun and not self.force:
                for p in (mesh_p, key_p):
                    if p.exists():
                        raise MeshmarkError(f"{p} exists and was not written by a batch into "
                                            f"{self.out}; use --force to overwrite it")
            todo.append((it, sha))
        if other_options:
            raise MeshmarkError(
                f"{len(other_options)} completed item(s) in {self.out} (e.g. "
                f"{other_options[0]}) were embedded with other options; use the same "
                "options, another --out, or --force to embed them again")
        return todo, skipped

    @staticmethod
    def _intact(rec: dict[str, Any], mesh_p: Path, key_p: Path) -> bool:
        from meshmark.files import file_sha256

        try:
            return (mesh_p.is_file() and key_p.is_file()
                    and file_sha256(mesh_p) == rec.get("mesh_sha256")
                    and file_sha256(key_p) == rec.get("key_sha256"))
        except OSError:
            return False

    # ---------------------------------------------------------------- running
    def tasks(self, todo: Sequence[tuple[Source, str | None]],
              rows: list[dict[str, Any]]) -> Iterator[Task]:
        """Work items, read lazily; an unreadable input becomes a failed row at once."""
        for it, sha in todo:
            t0 = time.perf_counter()
            try:
                data = read_input(it.path)
            except (OSError, MeshmarkError) as exc:
                rows.append({"item": it.name, "status": FAILED, "error": one_line(exc)})
                continue
            seed = self.options.seed if self.options.seed is not None else secrets.randbits(63)
            yield Task(embed_item, {"item": it.name, "data": data, "seed": seed,
                                    "options": self.options.kwargs(),
                                    "describe": self.register},
                       context={"source": it, "sha": sha,
                                "read_s": time.perf_counter() - t0})

    def run(self, client: Any, plan: Plan | None = None) -> int:
        """Run the batch on ``client`` (``plan``: the result of :meth:`plan`, if already
        made); returns the exit code (0 all processed, 2 any failed)."""
        self.out.mkdir(parents=True, exist_ok=True)
        with exclusive(self.out / LOCK_NAME):
            return self._run(client, plan)

    def _run(self, client: Any, plan: Plan | None) -> int:
        todo, skipped = plan if plan is not None else self.plan()
        journal = Journal(self.out / JOURNAL_NAME)
        report = Report(self.out / REPORT_STEM)
        reg_cm: Any = nullcontext(None)
        if self.register:
            from meshmark.registry import Registry

            reg_cm = Registry(self.registry, mode="create")
        progress = Progress(len(todo) + len(skipped), "embed", self.quiet)
        early: list[dict[str, Any]] = []
        try:
            with reg_cm as reg:
                for row in skipped:
                    self._row(row, report, progress)

                def handle(task: Task, result: dict[str, Any]) -> None:
                    ctx = task.context
                    result["read_s"] = ctx["read_s"]
                    if result["status"] == OK:
                        result = self._commit(ctx["source"], ctx["sha"], result, journal, reg)
                    self._flush(early, report, progress)
                    self._row(result, report, progress)

                run(client, self.tasks(todo, early), handle)
                self._flush(early, report, progress)
        finally:
            progress.close()
            journal.close()
            report.close()
        return 2 if self.counts[FAILED] else 0

    def _flush(self, early: list[dict[str, Any]], report: Report, progress: Progress) -> None:
        while early:
            self._row(early.pop(0), report, progress)

    def _row(self, row: dict[str, Any], report: Report, progress: Progress) -> None:
        clean = {k: v for k, v in row.items() if k not in ("mesh", "key_text", "descriptor")}
        self.counts[clean["status"]] += 1
        report.write(clean)
        progress.update(clean["status"])
        if self.json_lines:
            self.emit(json.dumps(clean))

    def _cleanup(self, it: Source, reg: Any) -> None:
        """Remove what an interrupted run may have left for this item: temporary files of
        its outputs, and its unfinished key (with the registry entry made from it)."""
        from meshmark.files import file_sha256

        mesh_p, key_p = self._paths(it)
        for p in (mesh_p, key_p):
            clean_leftovers(p)  # the files of a killed run's group commit, stale temp files
            if p.parent.is_dir():
                # and, whatever their age, this item's other FileSet leftovers (temporary
                # ".<stem>.<pid>.<random>.tmp<suffix>", the commit journal): the folder
                # lock says no other batch is writing them
                for tmp in p.parent.glob(f".{p.stem}.*.tmp{p.suffix}"):
                    tmp.unlink(missing_ok=True)
                p.with_name(f".{p.name}{JOURNAL_SUFFIX}").unlink(missing_ok=True)
        if key_p.is_file():
            if reg is not None:
                try:
                    key_sha = file_sha256(key_p)
                    src_sha = file_sha256(it.path)
                    for e in reg.list():
                        if e.sha256 == src_sha and hashlib.sha256(
                                reg.key_json(e.id).encode()).hexdigest() == key_sha:
                            reg.remove(e.id)
                except OSError:
                    pass
            key_p.unlink()  # before the new mesh: never an old key beside a new mesh

    def _commit(self, it: Source, sha: str | None, result: dict[str, Any], journal: Journal,
                reg: Any) -> dict[str, Any]:
        """Write one finished item: begin line, mesh and key (one FileSet, mesh renamed
        first), registry entry, done line."""
        from meshmark.registry.descriptors import DESCRIPTOR_VERSION

        t0 = time.perf_counter()
        mesh_p, key_p = self._paths(it)
        mesh_bytes, key_text = result.pop("mesh"), result.pop("key")
        descriptor = result.pop("descriptor", None)
        row = dict(result, output=str(mesh_p), key=str(key_p), registered=None)
        try:
            journal.append({"event": "begin", "item": it.name, "time": time.time()})
            self._cleanup(it, reg)
            mesh_p.parent.mkdir(parents=True, exist_ok=True)
            # force: plan() allowed these targets (ours from an earlier run, or --force)
            with FileSet(force=True) as files:
                files.add_bytes(mesh_p, mesh_bytes)
                files.add_bytes(key_p, key_text)
                files.commit()
                if reg is not None:  # inside the block: a failure removes both files
                    entry = reg.add(it.path, key_text, descriptor,
                                    descriptor_version=DESCRIPTOR_VERSION,
                                    n_vertices=result["vertices"], n_faces=result["faces"],
                                    name=it.name)
                    row["registered"] = entry.id
            row["write_s"] = time.perf_counter() - t0
            journal.append({
                "event": "done", "item": it.name, "time": time.time(), "input": str(it.path),
                "input_sha256": sha, "options": self.options.fingerprint(),
                "mesh": it.name, "key": key_name(it.name),
                "mesh_sha256": hashlib.sha256(mesh_bytes).hexdigest(),
                "key_sha256": hashlib.sha256(key_text.encode()).hexdigest(),
                "registered": row["registered"],
                "row": {k: v for k, v in row.items() if k != "status"}})
        except (OSError, MeshmarkError) as exc:
            return dict(row, status=FAILED, error=f"cannot write the outputs: {one_line(exc)}",
                        output=None, key=None, registered=None)
        return row
