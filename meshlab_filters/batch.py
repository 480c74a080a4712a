"""Batch embedding, scanning and verification of mesh catalogues on Dask (issue 14).

The engine behind ``meshmark batch embed|scan|verify`` (:mod:`meshlab_filters.cli_batch`).

Shape of a batch
----------------
* **Items** come from files, folders (searched recursively for :data:`MESH_EXTENSIONS`) and
  manifests (``.csv`` with a header row, or ``.json``: a list of strings or objects).
  Every item gets a *name*: its path relative to the folder it was found in (a file given
  directly, or listed in a manifest outside the manifest's folder, is named by its file
  name). ``batch embed`` writes ``OUT/<name>`` (the marked mesh, same format) and
  ``OUT/<name without extension>.key.json``; two items that would write the same file are
  refused before any work starts.
* **Work items carry bytes**: the client reads each input file and submits its bytes (and,
  for a scan, the bytes of the candidate originals and their key text), so Dask workers
  need no shared disk. A worker parses the bytes in a private temporary folder, computes,
  and returns bytes/text/numbers; only the client writes files, the journal, the report
  and the registry (SQLite is single-writer). The per-item worker functions are the
  ``*_item`` functions below and nothing else runs on workers.
* **Resumable and lossless** (``batch embed``): ``OUT/.meshmark-batch.jsonl`` is an
  append-only journal, fsync'ed per line. Per finished item the client appends a
  ``begin`` line, writes the mesh (atomic: temp name, fsync, rename), then the key
  (atomic), then registers it, then appends a ``done`` line with the input's sha256 and
  the outputs' sha256. A rerun skips an item whose ``done`` line matches the input's
  current hash and the batch's options and whose outputs are intact; anything else is
  redone, its leftovers (temporary files, a key from an interrupted run and its registry
  entry) removed first. A kill at any point therefore leaves complete items plus leftovers
  of at most the items in flight, which the rerun replaces. A mesh is always written
  before its key, and an old key is removed before a new mesh replaces its mesh, so a key
  never sits next to a mesh it does not belong to.
* **One bad file is one failed row**: every worker function catches its errors and returns
  them; a task whose worker died (``KilledWorker``) becomes a failed row too.

Reports: ``report.csv`` and ``report.jsonl`` (columns :data:`REPORT_COLUMNS`), written to a
temporary name as results arrive and renamed into place at the end.
"""

from __future__ import annotations

import csv
import hashlib
import io as _io
import json
import logging
import os
import secrets
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from meshmark.errors import MeshmarkError

MESH_EXTENSIONS = ("obj", "off", "ply", "stl")
"""Extensions (lower case, no dot) that a folder search picks up."""

MANIFEST_EXTENSIONS = ("csv", "json")
"""A SOURCE with one of these extensions is a manifest, not a mesh."""

JOURNAL_NAME = ".meshmark-batch.jsonl"
LOCK_NAME = ".meshmark-batch.lock"
KEY_SUFFIX = ".key.json"
REPORT_STEM = "report"

MAX_ITEM_BYTES = 2 << 30
"""Input files above 2 GiB are failed rows, not work items (bytes travel to a worker)."""

MAX_MANIFEST_BYTES = 64 << 20
"""A manifest above 64 MiB is refused (bounded cost of untrusted input, SPEC §5)."""

REPORT_COLUMNS = (
    "item", "status", "present", "correlation", "false_positive_probability", "message",
    "original", "error", "vertices", "bits", "scheme", "output", "key", "registered",
    "worker", "read_s", "parse_s", "embed_s", "describe_s", "compute_s", "write_s", "total_s",
    "cpu_s",
)

OK, FAILED, SKIPPED = "ok", "failed", "skipped"

log = logging.getLogger(__name__)


# =========================================================================== item discovery


@dataclass(frozen=True)
class Source:
    """One input file: its path and its batch name (relative POSIX path, with extension)."""

    path: Path
    name: str


def _ext(path: Path) -> str:
    return path.suffix.lower().lstrip(".")


def _read_manifest(path: Path, columns: Sequence[str]) -> list[dict[str, str]]:
    """Rows of a manifest as dicts with (at least) the first of ``columns`` set.

    CSV: a header row naming the columns (``path`` for embed/scan; ``original``,
    ``suspect``, ``key`` for verify), one item per row, blank rows ignored. JSON: a list of
    strings (the first column) or of objects with those keys.
    """
    try:
        size = path.stat().st_size
        if size > MAX_MANIFEST_BYTES:
            raise MeshmarkError(f"manifest {path} is {size} bytes; at most "
                                f"{MAX_MANIFEST_BYTES} are read")
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise MeshmarkError(f"cannot read manifest {path}: {exc}") from None
    rows: list[dict[str, str]] = []
    if _ext(path) == "json":
        try:
            doc = json.loads(text)
        except ValueError as exc:
            raise MeshmarkError(f"manifest {path} is not valid JSON: {exc}") from None
        if not isinstance(doc, list):
            raise MeshmarkError(f"manifest {path} must be a JSON list")
        for i, entry in enumerate(doc):
            if isinstance(entry, str):
                entry = {columns[0]: entry}
            if not isinstance(entry, dict) or not all(
                    isinstance(entry.get(c), str) and entry.get(c) for c in columns):
                raise MeshmarkError(f"manifest {path} entry {i}: expected a path string or "
                                    f"an object with string fields {', '.join(columns)}")
            rows.append({k: v for k, v in entry.items() if isinstance(v, str)})
        return rows
    reader = csv.DictReader(_io.StringIO(text))
    header = [h.strip() for h in (reader.fieldnames or [])]
    missing = [c for c in columns if c not in header]
    if missing:
        raise MeshmarkError(f"manifest {path} has no column {', '.join(missing)} "
                            f"(header: {', '.join(header) or 'none'})")
    reader.fieldnames = header
    for line, row in enumerate(reader, start=2):
        clean = {k: (v or "").strip() for k, v in row.items() if isinstance(k, str)}
        if not any(clean.values()):
            continue
        empty = [c for c in columns if not clean.get(c)]
        if empty:
            raise MeshmarkError(f"manifest {path} line {line}: empty {', '.join(empty)}")
        rows.append(clean)
    return rows


def read_verify_manifest(manifest: Path) -> list[dict[str, str]]:
    """The rows of a ``batch verify`` manifest (columns ``original``, ``suspect``, ``key``).
    Raises :class:`MeshmarkError` when it is unreadable, malformed or empty."""
    rows = _read_manifest(manifest, ("original", "suspect", "key"))
    if not rows:
        raise MeshmarkError(f"manifest {manifest} lists no rows")
    return rows


def _manifest_path(manifest: Path, value: str) -> Path:
    """A manifest entry's path; relative ones are relative to the manifest's folder."""
    p = Path(value).expanduser()
    return p if p.is_absolute() else manifest.parent / p


def _name_in(root: Path, path: Path) -> str:
    """Path of ``path`` relative to ``root`` when inside it, else its file name."""
    try:
        return path.resolve().relative_to(root.resolve()).as_posix()
    except ValueError:
        return path.name


def discover(sources: Sequence[str | os.PathLike], *,
             exclude: Path | None = None) -> list[Source]:
    """Every input item of SOURCES (files, folders searched recursively, manifests).

    Folders yield the files with an extension of :data:`MESH_EXTENSIONS` (case-insensitive,
    hidden files and folders skipped), in sorted order; a manifest's ``path`` column
    (CSV) or list (JSON) yields its entries (missing files become failed rows later, so
    that one bad row does not stop the batch). Raises :class:`MeshmarkError` when a
    SOURCE does not exist or nothing was found. Files under ``exclude`` (the output
    folder, when it lies inside a source folder) are not items.
    """
    found: list[Source] = []
    skip = exclude.resolve() if exclude is not None else None
    for s in sources:
        p = Path(s).expanduser()
        if p.is_dir():
            for f in sorted(p.rglob("*")):
                rel = f.relative_to(p)
                if any(part.startswith(".") for part in rel.parts):
                    continue  # our own temp files and journal, editors' dot files
                if skip is not None and f.resolve().is_relative_to(skip):
                    continue
                if f.is_file() and _ext(f) in MESH_EXTENSIONS:
                    found.append(Source(f, rel.as_posix()))
        elif p.is_file() and _ext(p) in MANIFEST_EXTENSIONS:
            for row in _read_manifest(p, ("path",)):
                f = _manifest_path(p, row["path"])
                found.append(Source(f, row.get("name") or _name_in(p.parent, f)))
        elif p.exists():
            found.append(Source(p, p.name))
        else:
            raise MeshmarkError(f"source {p} does not exist")
    unique: dict[tuple[str, str], Source] = {}
    for src in found:  # a file reached twice under one name (folder + manifest) is one item
        unique.setdefault((str(src.path.resolve()), src.name), src)
    found = list(unique.values())
    if not found:
        raise MeshmarkError("no mesh files found in the given sources (searched for "
                            f"{', '.join('.' + e for e in MESH_EXTENSIONS)})")
    return found


def key_name(name: str) -> str:
    """Batch key file name of an item name: ``a/b/cow.obj`` -> ``a/b/cow.key.json``."""
    stem = name.rsplit(".", 1)[0] if "." in name.rsplit("/", 1)[-1] else name
    return stem + KEY_SUFFIX


def check_names(items: Sequence[Source]) -> None:
    """Refuse two items that would write the same output (or key) file.

    Compared case-insensitively (two names that differ only in case are one file on
    macOS and Windows), and a name must stay inside the output folder.
    """
    seen: dict[str, str] = {}
    for it in items:
        parts = Path(it.name).parts
        if Path(it.name).is_absolute() or ".." in parts or not parts:
            raise MeshmarkError(f"item name {it.name!r} ({it.path}) leaves the output folder")
        if it.name.endswith(KEY_SUFFIX) or Path(it.name).name.startswith("."):
            raise MeshmarkError(f"item name {it.name!r} ({it.path}) is reserved for batch "
                                "files")
        for target in {it.name, key_name(it.name)}:
            folded = target.casefold()
            if folded in seen and seen[folded] != str(it.path):
                raise MeshmarkError(
                    f"name collision: {seen[folded]} and {it.path} would both write "
                    f"{target} (rename one, or give them separate batches)")
            seen[folded] = str(it.path)


def read_input(path: Path) -> bytes:
    """The bytes of one input file for a work item (regular files only: FIFOs and devices
    are not read; at most :data:`MAX_ITEM_BYTES`). Raises :class:`MeshmarkError`."""
    if not path.is_file():
        why = "it is not a regular file" if path.exists() else "file does not exist"
        raise MeshmarkError(f"cannot read {path}: {why}")
    size = path.stat().st_size
    if size > MAX_ITEM_BYTES:
        raise MeshmarkError(f"cannot read {path}: {size} bytes, more than the batch limit "
                            f"of {MAX_ITEM_BYTES}")
    return path.read_bytes()


# =========================================================================== worker side


@contextmanager
def _worker_env() -> Iterator[None]:
    """One BLAS/OpenMP thread inside a worker function (one task per core; nested BLAS
    threads on a loaded machine only add contention). Works on any cluster, also on
    workers this client did not start."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl ships with the meshlab extra
        yield
        return
    with threadpool_limits(limits=1):
        yield


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().name)
    except (ImportError, ValueError):
        return f"pid {os.getpid()}"


def _one_line(exc: BaseException, tmp: str | None = None, name: str | None = None) -> str:
    """An exception as one line, with the worker's private temp path replaced by the item."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    if tmp and name:
        text = text.replace(tmp, name)
    if not isinstance(exc, MeshmarkError):
        text = f"{type(exc).__name__}: {text}"
    return text


def _parse(folder: str, name: str, data: bytes) -> Any:
    """``load_mesh`` of bytes: written to ``folder/<file name>`` (load_mesh needs a path,
    and the extension chooses the reader)."""
    from meshlab_filters.io import load_mesh

    p = Path(folder) / Path(name).name
    p.write_bytes(data)
    return load_mesh(p)


def _failed(item: str, exc: BaseException, tmp: str | None, name: str,
            timings: dict[str, float]) -> dict[str, Any]:
    return {"item": item, "status": FAILED, "error": _one_line(exc, tmp, name),
            "worker": _worker_name(), **timings}


def embed_item(work: dict[str, Any]) -> dict[str, Any]:
    """Worker function of ``batch embed``: one mesh's bytes in, marked bytes + key out.

    ``work``: ``item`` (name), ``data`` (input file bytes), ``seed``, ``options``
    (keyword arguments of :func:`meshmark.embed` but the seed), ``describe`` (also compute
    the registry descriptor rows). Returns a dict with ``status`` ``ok`` and ``mesh``
    (bytes, same format as the input), ``key`` (JSON text), ``descriptor``
    ((N_ROWS, D) float32 or ``None``), ``vertices``, ``faces``, ``bits``, ``scheme``,
    ``worker`` and timings (``parse_s``, ``compute_s``, ``total_s``); or ``status``
    ``failed`` and a one-line ``error``. Never raises for a bad input.

    This is the one place where a batch embeds; the lead can point it at the core's
    embed use case without touching the client.
    """
    import meshmark

    t0 = time.perf_counter()
    c0 = time.process_time()  # CPU seconds: the load-independent cost (wall time is not)
    name = work["item"]
    timings: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="meshmark-batch-") as tmp, _worker_env():
        try:
            mesh = _parse(tmp, name, work["data"])
            timings["parse_s"] = time.perf_counter() - t0
            t1 = time.perf_counter()
            c1 = time.process_time()
            V_w, key = meshmark.embed(mesh.V, mesh.F, seed=int(work["seed"]),
                                      **work["options"])
            timings["embed_s"] = time.perf_counter() - t1
            timings["embed_cpu_s"] = time.process_time() - c1
            descriptor = None
            if work.get("describe"):  # the registry's share, on the worker too
                from meshmark.descriptors import augmented_descriptors

                t2, c2 = time.perf_counter(), time.process_time()
                descriptor = augmented_descriptors(mesh.V, mesh.F)
                timings["describe_s"] = time.perf_counter() - t2
                timings["describe_cpu_s"] = time.process_time() - c2
            timings["compute_s"] = time.perf_counter() - t1
            from meshlab_filters.io import save_mesh_like

            out = Path(tmp) / "out" / Path(name).name
            out.parent.mkdir()
            save_mesh_like(mesh, V_w, out)
            data = out.read_bytes()
        except Exception as exc:  # one bad file is one failed row, never the batch
            timings["total_s"] = time.perf_counter() - t0
            return _failed(name, exc, tmp, name, timings)
    timings["total_s"] = time.perf_counter() - t0
    timings["cpu_s"] = time.process_time() - c0
    return {"item": name, "status": OK, "mesh": data, "key": key.to_json(),
            "descriptor": descriptor, "vertices": int(len(mesh.V)), "faces": int(len(mesh.F)),
            "bits": int(key.bits), "scheme": key.scheme, "message": key.message,
            "worker": _worker_name(), "error": None, **timings}


def describe_item(work: dict[str, Any]) -> dict[str, Any]:
    """Worker function, first stage of ``batch scan``: the suspect's shape descriptor.

    ``work``: ``item``, ``data``. Returns ``status``, ``descriptor`` ((D,) float32),
    ``vertices``, timings, or a failed row.
    """
    from meshlab_filters.cli_registry import mesh_descriptor

    t0 = time.perf_counter()
    name = work["item"]
    timings: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="meshmark-batch-") as tmp, _worker_env():
        try:
            mesh = _parse(tmp, name, work["data"])
            timings["parse_s"] = time.perf_counter() - t0
            t1 = time.perf_counter()
            desc = mesh_descriptor(mesh.V, mesh.F)
            timings["compute_s"] = time.perf_counter() - t1
        except Exception as exc:
            timings["total_s"] = time.perf_counter() - t0
            return _failed(name, exc, tmp, name, timings)
    timings["total_s"] = time.perf_counter() - t0
    return {"item": name, "status": OK, "descriptor": desc, "vertices": int(len(mesh.V)),
            "worker": _worker_name(), **timings}


def _verdict(result: Any) -> dict[str, Any]:
    """The report's verdict fields of a ``meshmark.VerifyResult`` (``None``: absent)."""
    if result is None:
        return {"present": False, "correlation": 0.0, "false_positive_probability": 1.0,
                "message": None}
    d = result.to_dict()
    return {"present": d["present"], "correlation": d["correlation"],
            "false_positive_probability": d["false_positive_probability"],
            "message": d["message"], "bits": d["bits"], "bit_errors": d["bit_errors"]}


def scan_item(work: dict[str, Any]) -> dict[str, Any]:
    """Worker function, second stage of ``batch scan``: re-rank and verify the candidates.

    ``work``: ``item``, ``data`` (suspect bytes), ``threshold``, ``top``, ``candidates``:
    the registry's descriptor ranking, closest first, each a dict with ``entry`` (the
    :class:`~meshmark.registry.Entry` as a dict), ``distance``, ``data`` (the stored
    original's bytes) and ``key`` (its key JSON), and ``exhaustive``. The steps of
    :func:`meshlab_filters.cli_registry.identify_and_verify` — :func:`~meshlab_filters.
    cli_registry.rerank` by registration residual, then verify in that order until one
    reads present — with one difference: when some re-ranked candidates fit (residual <
    ``RESIDUAL_FIT``) only those are verified (unless ``exhaustive``). Measured in
    cli_registry: true originals fit with ≤ 0.03 after every SPEC §4 attack, wrong ones
    ≥ 0.2; when none was re-ranked or none fits (e.g. an unrelated upload), every
    candidate is verified as ``verify --registry`` does.
    Returns the verdict, ``original`` (entry name or ``None``),
    ``original_id``, ``tried`` (attempts) and timings, or a failed row.
    """
    import meshmark
    from meshlab_filters.cli_registry import RESIDUAL_FIT, Attempt, rerank
    from meshmark.registry import Entry, Match

    t0 = time.perf_counter()
    name = work["item"]
    timings: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="meshmark-batch-") as tmp, _worker_env():
        try:
            suspect = _parse(tmp, name, work["data"])
            timings["parse_s"] = time.perf_counter() - t0
            t1 = time.perf_counter()
            # the stored originals, in this worker's own folder (no shared disk)
            matches, keys = [], {}
            for i, cand in enumerate(work["candidates"]):
                e = dict(cand["entry"])
                obj = Path(tmp) / "originals" / f"{i}{e['ext']}"
                obj.parent.mkdir(exist_ok=True)
                obj.write_bytes(cand["data"])
                e["object_path"] = obj
                entry = Entry(**e)
                matches.append(Match(entry, float(cand["distance"])))
                keys[entry.id] = cand["key"]
            top = int(work["top"])
            # rerank registers only the candidates close by descriptor: measured, a
            # registration against a wrong original costs as much as a verify against it
            # (several seconds for a few thousand vertices), so measuring all is no saving
            matches = rerank(suspect.V, suspect.F, matches)[:top]
            fits = [m for m in matches if m.residual is not None and m.residual < RESIDUAL_FIT]
            if fits and not work.get("exhaustive"):
                matches = fits  # the plausible originals; the others cannot be the source
            attempts: list[Attempt] = []
            found = None
            for m in matches:
                try:
                    key = meshmark.Key.from_json(keys[m.entry.id])
                    orig = _parse(str(m.entry.object_path.parent), m.entry.object_path.name,
                                  m.entry.object_path.read_bytes())
                    result = meshmark.verify(orig.V, orig.F, suspect.V, suspect.F, key,
                                             threshold=float(work["threshold"]))
                except MeshmarkError as exc:  # a key that does not fit: record, go on
                    attempts.append(Attempt(m, None, _one_line(exc)))
                    continue
                attempts.append(Attempt(m, result, None))
                if result.present:
                    found = (m, result)
                    break
            timings["compute_s"] = time.perf_counter() - t1
        except Exception as exc:
            timings["total_s"] = time.perf_counter() - t0
            return _failed(name, exc, tmp, name, timings)
    timings["total_s"] = time.perf_counter() - t0
    row = {"item": name, "status": OK, "vertices": int(len(suspect.V)),
           "worker": _worker_name(), "error": None, "original": None, "original_id": None,
           **_verdict(found[1] if found else None), **timings}
    row["tried"] = [a.to_dict() for a in attempts]
    if found:
        row["original"] = found[0].entry.name
        row["original_id"] = found[0].entry.id
    return row


def verify_item(work: dict[str, Any]) -> dict[str, Any]:
    """Worker function of ``batch verify``: one (original, suspect, key) row.

    ``work``: ``item``, ``original``/``suspect`` (file names), ``original_data``,
    ``suspect_data`` (bytes), ``key`` (JSON text), ``threshold``. Returns the verdict and
    timings, or a failed row.
    """
    import meshmark

    t0 = time.perf_counter()
    name = work["item"]
    timings: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="meshmark-batch-") as tmp, _worker_env():
        try:
            key = meshmark.Key.from_json(work["key"])
            a, b = Path(tmp) / "a", Path(tmp) / "b"
            a.mkdir()
            b.mkdir()
            orig = _parse(str(a), work["original"], work["original_data"])
            susp = _parse(str(b), work["suspect"], work["suspect_data"])
            timings["parse_s"] = time.perf_counter() - t0
            t1 = time.perf_counter()
            result = meshmark.verify(orig.V, orig.F, susp.V, susp.F, key,
                                     threshold=float(work["threshold"]))
            timings["compute_s"] = time.perf_counter() - t1
        except Exception as exc:
            timings["total_s"] = time.perf_counter() - t0
            err = _one_line(exc, str(Path(tmp) / "a" / Path(work["original"]).name),
                            work["original"])
            row = _failed(name, Exception(err), str(Path(tmp) / "b" /
                                                    Path(work["suspect"]).name),
                          work["suspect"], timings)
            row["error"] = row["error"].removeprefix("Exception: ")
            return row
    timings["total_s"] = time.perf_counter() - t0
    return {"item": name, "status": OK, "vertices": int(len(susp.V)), "worker": _worker_name(),
            "error": None, **_verdict(result), **timings}


# =========================================================================== journal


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


# =========================================================================== reports


def _csv_value(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


class Report:
    """``<prefix>.csv`` and ``<prefix>.jsonl``, a row per item, written as rows arrive.

    Rows go to hidden temporary files next to the targets (flushed per row) that
    :meth:`close` renames into place, so a report file is always a complete report (of
    this run, or of the previous one after a kill).
    """

    def __init__(self, prefix: Path) -> None:
        self.csv_path = prefix.with_name(prefix.name + ".csv")
        self.jsonl_path = prefix.with_name(prefix.name + ".jsonl")
        for p in (self.csv_path, self.jsonl_path):
            if not p.parent.is_dir():
                raise MeshmarkError(f"cannot write report {p}: folder {p.parent} does not "
                                    "exist")
            if p.is_dir():
                raise MeshmarkError(f"cannot write report {p}: it is a directory")
        self._tmp = [p.with_name(f".{p.name}.partial") for p in (self.csv_path,
                                                                   self.jsonl_path)]
        self._csv = open(self._tmp[0], "w", newline="", encoding="utf-8")  # noqa: SIM115
        self._jsonl = open(self._tmp[1], "w", encoding="utf-8")  # noqa: SIM115
        self._writer = csv.DictWriter(self._csv, fieldnames=REPORT_COLUMNS,
                                      extrasaction="ignore")
        self._writer.writeheader()

    def write(self, row: dict[str, Any]) -> None:
        self._writer.writerow({k: _csv_value(row.get(k)) for k in REPORT_COLUMNS})
        self._jsonl.write(json.dumps(row) + "\n")
        self._csv.flush()
        self._jsonl.flush()

    def close(self) -> None:
        """Flush, fsync and rename the report files into place."""
        for fh, tmp, final in ((self._csv, self._tmp[0], self.csv_path),
                               (self._jsonl, self._tmp[1], self.jsonl_path)):
            fh.flush()
            os.fsync(fh.fileno())
            fh.close()
            os.replace(tmp, final)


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


# =========================================================================== Dask


@dataclass
class Task:
    """One submission: a worker function, its work dict, and client-side context."""

    fn: Callable[[dict[str, Any]], dict[str, Any]]
    work: dict[str, Any]
    context: Any = None


@contextmanager
def dask_client(jobs: int | None, scheduler: str | None) -> Iterator[Any]:
    """A ``distributed.Client``: to ``scheduler`` (``tcp://host:port``) if given, else to a
    fresh ``LocalCluster`` of ``jobs`` single-threaded worker processes (default: the
    number of cores) with one BLAS thread each. Closed (and the cluster shut down) on exit.
    Raises :class:`MeshmarkError` when the scheduler cannot be reached.
    """
    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError:
        raise MeshmarkError("meshmark batch needs Dask: pip install 'meshmark[batch]'") from None
    # Dask logs worker start/stop and shutdown chatter at INFO/WARNING on stderr; the
    # batch reports its own errors per item, so only real errors are let through.
    for name in ("distributed", "distributed.nanny", "distributed.worker",
                 "distributed.scheduler", "distributed.core", "distributed.comm"):
        logging.getLogger(name).setLevel(logging.ERROR)
    cluster = None
    one_thread = {v: "1" for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                                   "BLIS_NUM_THREADS", "VECLIB_MAXIMUM_THREADS",
                                   "NUMEXPR_NUM_THREADS")}
    try:
        if scheduler:
            try:
                client = Client(scheduler, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise MeshmarkError(f"cannot reach the Dask scheduler {scheduler}: "
                                    f"{' '.join(str(exc).split())}") from None
        else:
            n = jobs or os.cpu_count() or 1
            # worker processes exit by themselves when this process dies (distributed
            # watches the parent through a pipe), also after a kill -9
            with dask.config.set({"distributed.nanny.pre-spawn-environ": one_thread}):
                # no dashboard; the scheduler's HTTP routes (health, metrics) on a free
                # port instead of 8787, which another cluster on the machine may hold
                cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=logging.ERROR,
                                       env=one_thread, host="127.0.0.1",
                                       scheduler_kwargs={"dashboard": False,
                                                         "dashboard_address": "127.0.0.1:0"})
            client = Client(cluster)
    except MeshmarkError:
        raise
    except Exception as exc:
        raise MeshmarkError(f"cannot start Dask: {_one_line(exc)}") from None
    try:
        yield client
    finally:
        try:
            client.close(timeout=10)
        finally:
            if cluster is not None:
                cluster.close(timeout=10)


def run(client: Any, tasks: Iterable[Task],
        handle: Callable[[Task, dict[str, Any]], Task | None], *,
        window: int | None = None) -> None:
    """Submit ``tasks`` and call ``handle(task, result)`` in completion order.

    At most ``window`` tasks (default: 2 per worker thread + 2) are in flight, so the
    client holds the bytes of only a few items at a time, however large the catalogue.
    ``handle`` may return a follow-up :class:`Task` (the scan's second stage), which is
    submitted at once. A task whose worker died or that raised becomes a failed result
    ``{"item", "status": "failed", "error"}``.
    """
    from distributed import as_completed

    if window is None:
        window = 2 * max(1, sum(client.nthreads().values())) + 2
    queue = iter(tasks)
    inflight: dict[str, Task] = {}
    ac = as_completed()

    def submit(task: Task) -> None:
        fut = client.submit(task.fn, task.work, pure=False)
        inflight[fut.key] = task
        ac.add(fut)

    def top_up() -> None:
        while len(inflight) < window:
            task = next(queue, None)
            if task is None:
                return
            submit(task)

    top_up()
    for fut in ac:
        task = inflight.pop(fut.key)
        try:
            result = fut.result()
        except Exception as exc:  # KilledWorker, a task that raised, a lost connection
            result = {"item": task.work.get("item"), "status": FAILED,
                      "error": f"task failed on the cluster: {_one_line(exc)}"}
        fut.release()
        follow = handle(task, result)
        if follow is not None:
            submit(follow)
        top_up()


class Progress:
    """tqdm bar on stderr: items done, failed, rate. Off with ``quiet`` or when stderr is
    not a terminal (logs and pipes get no carriage returns)."""

    def __init__(self, total: int, label: str, quiet: bool) -> None:
        self.failed = 0
        enabled = not quiet and sys.stderr.isatty()
        self._bar: Any = None
        if enabled:
            from tqdm import tqdm

            self._bar = tqdm(total=total, desc=label, unit="item", file=sys.stderr,
                             dynamic_ncols=True)

    def update(self, status: str) -> None:
        if status == FAILED:
            self.failed += 1
        if self._bar is not None:
            self._bar.set_postfix(failed=self.failed, refresh=False)
            self._bar.update(1)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


# =========================================================================== batch embed


@contextmanager
def _exclusive(path: Path) -> Iterator[None]:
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


@dataclass(frozen=True)
class EmbedOptions:
    """``meshmark.embed`` keyword arguments of a batch; ``seed=None``: a random secret per
    item (``secrets.randbits(63)``), recorded only in the item's key."""

    bits: int
    message: str | None
    strength: float
    patch_size: int
    band: float
    scheme: str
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

    def plan(self) -> tuple[list[tuple[Source, str | None]], list[dict[str, Any]]]:
        """Split the items into work (with the input's sha256, ``None`` if unreadable) and
        skipped rows, before anything is written. Raises :class:`MeshmarkError` when a
        target file exists that no run of this batch wrote (unless ``force``), or when a
        completed item was embedded with other options (unless ``force``)."""
        from meshmark.registry import file_sha256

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
        from meshmark.registry import file_sha256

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
                rows.append({"item": it.name, "status": FAILED, "error": _one_line(exc)})
                continue
            seed = self.options.seed if self.options.seed is not None else secrets.randbits(63)
            yield Task(embed_item, {"item": it.name, "data": data, "seed": seed,
                                    "options": self.options.kwargs(),
                                    "describe": self.register},
                       context={"source": it, "sha": sha,
                                "read_s": time.perf_counter() - t0})

    def run(self, client: Any,
            plan: tuple[list[tuple[Source, str | None]], list[dict[str, Any]]] | None = None
            ) -> int:
        """Run the batch on ``client`` (``plan``: the result of :meth:`plan`, if already
        made); returns the exit code (0 all processed, 2 any failed)."""
        self.out.mkdir(parents=True, exist_ok=True)
        with _exclusive(self.out / LOCK_NAME):
            return self._run(client, plan)

    def _run(self, client: Any,
             plan: tuple[list[tuple[Source, str | None]], list[dict[str, Any]]] | None
             ) -> int:
        todo, skipped = plan if plan is not None else self.plan()
        journal = Journal(self.out / JOURNAL_NAME)
        report = Report(self.out / REPORT_STEM)
        reg_cm = nullcontext(None)
        if self.register:
            from meshmark.registry import Registry

            reg_cm = Registry(self.registry)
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
        """Remove what an interrupted run may have left for this item: temp files of its
        outputs, and its unfinished key (with the registry entry made from it)."""
        mesh_p, key_p = self._paths(it)
        for p in (mesh_p, key_p):
            if p.parent.is_dir():
                for tmp in p.parent.glob(f".{p.stem}.*.tmp{p.suffix}"):
                    tmp.unlink(missing_ok=True)
        if key_p.is_file():
            if reg is not None:
                from meshmark.registry import file_sha256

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
        """Write one finished item: begin line, mesh, key, registry entry, done line."""
        from meshlab_filters.io import atomic_write
        from meshmark.descriptors import DESCRIPTOR_VERSION

        t0 = time.perf_counter()
        mesh_p, key_p = self._paths(it)
        mesh_bytes, key_text = result.pop("mesh"), result.pop("key")
        descriptor = result.pop("descriptor", None)
        row = dict(result, output=str(mesh_p), key=str(key_p), registered=None)
        written: list[Path] = []
        try:
            journal.append({"event": "begin", "item": it.name, "time": time.time()})
            self._cleanup(it, reg)
            mesh_p.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(mesh_p, mesh_bytes, force=True)
            written.append(mesh_p)
            atomic_write(key_p, key_text, force=True)
            written.append(key_p)
            if reg is not None:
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
            for p in reversed(written):  # all or nothing per item: key first, then mesh
                p.unlink(missing_ok=True)
            return dict(row, status=FAILED, error=f"cannot write the outputs: {_one_line(exc)}",
                        output=None, key=None, registered=None)
        return row


# =========================================================================== scan / verify


@dataclass
class ReadBatch:
    """``batch scan`` and ``batch verify``: nothing but the report is written."""

    report_prefix: Path | None
    threshold: float = 0.8
    json_lines: bool = False
    quiet: bool = False
    emit: Callable[[str], None] = print
    counts: dict[str, int] = field(default_factory=lambda: {OK: 0, FAILED: 0, SKIPPED: 0})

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
        else:
            verdict = "PRESENT" if row.get("present") else "absent"
            line = (f"{row['item']}: {verdict} (correlation {row.get('correlation', 0.0):.4f}, "
                    f"false-positive probability "
                    f"{row.get('false_positive_probability', 1.0):.3g})")
            if row.get("original"):
                line += f", original: {row['original']}"
            self.emit(line)


    def scan(self, client: Any, suspects: Sequence[Source], registry: str | None,
             top: int = 5, exhaustive: bool = False) -> int:
        """Identify and verify every suspect against the registry (see :func:`scan_item`);
        returns the exit code."""
        from meshlab_filters.cli_registry import RERANK_CANDIDATES, registry_distance
        from meshmark.descriptors import DESCRIPTOR_VERSION
        from meshmark.registry import Registry, RegistryError

        with Registry(registry) as reg:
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
                                      "error": _one_line(exc)})
                        continue
                    yield Task(describe_item, {"item": s.name, "data": data},
                               context={"source": s, "data": data,
                                        "read_s": time.perf_counter() - t0})

            def handle(task: Task, result: dict[str, Any]) -> Task | None:
                ctx = task.context
                src: Source = ctx["source"]
                while early:
                    self._row(early.pop(0), report, progress)
                if task.fn is describe_item and result["status"] == OK:
                    t0 = time.perf_counter()
                    try:
                        matches = reg.identify(result["descriptor"],
                                               descriptor_version=DESCRIPTOR_VERSION,
                                               distance=registry_distance,
                                               top=max(top, RERANK_CANDIDATES))
                        cands = [{"entry": {k: v for k, v in vars(m.entry).items()},
                                  "distance": m.distance,
                                  "data": read_input(m.entry.object_path),
                                  "key": reg.key_json(m.entry.id)} for m in matches]
                    except (OSError, MeshmarkError) as exc:
                        result = {"item": src.name, "status": FAILED,
                                  "error": f"cannot identify: {_one_line(exc)}"}
                    else:
                        for c in cands:
                            c["entry"]["object_path"] = str(c["entry"]["object_path"])
                        return Task(scan_item, {"item": src.name, "data": ctx["data"],
                                                "candidates": cands, "top": top,
                                                "exhaustive": exhaustive,
                                                "threshold": self.threshold},
                                    context={"source": src, "first": result,
                                             "read_s": ctx["read_s"],
                                             "identify_s": time.perf_counter() - t0})
                result.pop("descriptor", None)
                result["item"] = src.name
                result["input"] = str(src.path)
                result["read_s"] = ctx["read_s"]
                if task.fn is scan_item:
                    first = ctx["first"]
                    for k in ("parse_s", "compute_s", "total_s"):
                        if first.get(k) is not None and result.get(k) is not None:
                            result[k] = result[k] + first[k]
                    result["identify_s"] = ctx["identify_s"]
                self._row(result, report, progress)
                return None

            try:
                run(client, tasks(), handle)
                while early:
                    self._row(early.pop(0), report, progress)
            finally:
                progress.close()
                if report is not None:
                    report.close()
        return 2 if self.counts[FAILED] else 0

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
                paths = {c: _manifest_path(manifest, r[c]) for c in ("original", "suspect",
                                                                     "key")}
                t0 = time.perf_counter()
                try:
                    data = {c: read_input(p) for c, p in paths.items()}
                    key_text = data["key"].decode("utf-8")
                except (OSError, MeshmarkError, UnicodeDecodeError) as exc:
                    early.append({"item": item, "status": FAILED, "error": _one_line(exc)})
                    continue
                yield Task(verify_item, {"item": item, "original": paths["original"].name,
                                         "suspect": paths["suspect"].name,
                                         "original_data": data["original"],
                                         "suspect_data": data["suspect"], "key": key_text,
                                         "threshold": self.threshold},
                           context={"read_s": time.perf_counter() - t0,
                                    "original": str(paths["original"])})

        def handle(task: Task, result: dict[str, Any]) -> None:
            while early:
                self._row(early.pop(0), report, progress)
            result["read_s"] = task.context["read_s"]
            result["original"] = task.context["original"]
            self._row(result, report, progress)

        try:
            run(client, tasks(), handle)
            while early:
                self._row(early.pop(0), report, progress)
        finally:
            progress.close()
            if report is not None:
                report.close()
        return 2 if self.counts[FAILED] else 0
