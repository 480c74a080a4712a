"""The worker functions of a batch: the only code that runs on Dask workers.

Each takes one work dict (bytes, key text, numbers — never a path the worker would have
to see: workers need no shared disk), parses the bytes in a private temporary folder,
computes, and returns a dict of bytes/text/numbers. None of them writes an output file:
the client does (:mod:`meshlab_filters.batch.embed`). Every function catches the errors of
its item and returns them as a failed row, so one bad file never ends the batch.
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from meshmark.errors import MeshmarkError

OK, FAILED, SKIPPED = "ok", "failed", "skipped"

VERDICT_FIELDS = ("present", "correlation", "statistic", "false_alarm_probability",
                  "log10_false_alarm", "decision_rule", "false_positive_probability",
                  "threshold", "max_false_positive", "message", "bits", "bit_errors")
"""The fields of ``meshmark.VerifyResult.to_dict()`` a scan/verify row carries."""

WORKER_JOBS = 1
"""Threads of the core's eigen-solves inside a worker function. The core's default is
every core of the machine; a batch already runs one task per core (one single-threaded
worker process each, or ``--nthreads 1`` on a cluster), so more threads per task only
oversubscribe the machine."""


@contextmanager
def _worker_env() -> Iterator[None]:
    """One BLAS/OpenMP thread inside a worker function (one task per core; nested BLAS
    threads on a loaded machine only add contention). Works on any cluster, also on
    workers this client did not start."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl is in the batch extra
        yield
        return
    with threadpool_limits(limits=1):
        yield


def worker_name() -> str:
    """The Dask worker's name, or the process id outside a worker."""
    try:
        from distributed import get_worker

        return str(get_worker().name)
    except (ImportError, ValueError):
        return f"pid {os.getpid()}"


def one_line(exc: BaseException, replace: Mapping[str, str] | None = None) -> str:
    """An exception as one line; each key of ``replace`` (a worker's private temporary
    path) is replaced by its value (the item's name), so errors name what the user gave."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    for tmp, name in (replace or {}).items():
        text = text.replace(tmp, name)
    if not isinstance(exc, MeshmarkError):
        text = f"{type(exc).__name__}: {text}"
    return text


def _parse(folder: Path, name: str, data: bytes) -> Any:
    """``load_mesh`` of bytes: written to ``folder/<file name>`` (the reader needs a path,
    and the extension chooses it). Returns a ``meshmark.formats.LoadedMesh``."""
    from meshlab_filters.io import load_mesh

    folder.mkdir(parents=True, exist_ok=True)
    p = folder / Path(name).name
    p.write_bytes(data)
    return load_mesh(p)


def _load(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The ``load`` of :func:`meshmark.registry.identify.verify_candidates` on a worker."""
    from meshlab_filters.cli.registry import _load as load_arrays

    return load_arrays(path)


def _failed(item: str, exc: BaseException, replace: Mapping[str, str],
            timings: dict[str, float]) -> dict[str, Any]:
    return {"item": item, "status": FAILED, "error": one_line(exc, replace),
            "worker": worker_name(), **timings}


def verdict_fields(result: Any) -> dict[str, Any]:
    """The report's verdict fields of a ``meshmark.VerifyResult``; all ``None`` but
    ``present`` when no verdict was read (no registered original matched)."""
    if result is None:
        return {k: None for k in VERDICT_FIELDS} | {"present": False}
    doc = result.to_dict()
    return {k: doc.get(k) for k in VERDICT_FIELDS}


def _verify_with(rule: Mapping[str, Any]) -> Any:
    """``meshmark.verify`` with the batch's decision rule bound (``threshold``: the paper's
    rule when not ``None``; ``max_false_positive``: the calibrated one)."""
    import meshmark

    def verify(V_o: np.ndarray, F_o: np.ndarray, V_s: np.ndarray, F_s: np.ndarray,
               key: Any, bases: Any = None) -> Any:
        return meshmark.verify(V_o, F_o, V_s, F_s, key, threshold=rule["threshold"],
                               max_false_positive=rule["max_false_positive"], jobs=WORKER_JOBS,
                               bases=bases)

    return verify


# --------------------------------------------------------------------------- embed
def embed_item(work: dict[str, Any]) -> dict[str, Any]:
    """Worker function of ``batch embed``: one mesh's bytes in, marked bytes + key out.

    ``work``: ``item`` (name), ``data`` (input file bytes), ``seed``, ``options``
    (keyword arguments of :func:`meshmark.embed` but the seed), ``describe`` (also compute
    the registry descriptor rows). Returns a dict with ``status`` ``ok`` and ``mesh``
    (bytes, same format as the input: only the positions change), ``key`` (JSON text),
    ``descriptor`` ((N_ROWS, D) float32 or ``None``), ``vertices``, ``faces``, ``bits``,
    ``scheme``, ``worker`` and timings (``parse_s``, ``embed_s``, ``compute_s``,
    ``total_s``, ``cpu_s``); or ``status`` ``failed`` and a one-line ``error``.
    """
    import meshmark
    from meshlab_filters.io import PYMESHLAB
    from meshmark.formats import mesh_writer_like

    t0 = time.perf_counter()
    c0 = time.process_time()  # CPU seconds: the load-independent cost (wall time is not)
    name = work["item"]
    timings: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="meshmark-batch-") as tmp, _worker_env():
        names = {str(Path(tmp) / "in" / Path(name).name): name}
        try:
            mesh = _parse(Path(tmp) / "in", name, work["data"])
            timings["parse_s"] = time.perf_counter() - t0
            t1, c1 = time.perf_counter(), time.process_time()
            V_w, key = meshmark.embed(mesh.V, mesh.F, seed=int(work["seed"]), jobs=WORKER_JOBS,
                                      **work["options"])
            timings["embed_s"] = time.perf_counter() - t1
            timings["embed_cpu_s"] = time.process_time() - c1
            descriptor = None
            if work.get("describe"):  # the registry's share, on the worker too
                from meshmark.registry.descriptors import augmented_descriptors

                t2, c2 = time.perf_counter(), time.process_time()
                descriptor = augmented_descriptors(mesh.V, mesh.F)
                timings["describe_s"] = time.perf_counter() - t2
                timings["describe_cpu_s"] = time.process_time() - c2
            timings["compute_s"] = time.perf_counter() - t1
            # a scratch file, not an output: the client writes the output (FileSet)
            out = Path(tmp) / "out" / Path(name).name
            out.parent.mkdir()
            mesh_writer_like(mesh, V_w, out, fallback=PYMESHLAB)(out)
            data = out.read_bytes()
        except Exception as exc:  # one bad file is one failed row, never the batch
            timings["total_s"] = time.perf_counter() - t0
            return _failed(name, exc, names, timings)
    timings["total_s"] = time.perf_counter() - t0
    timings["cpu_s"] = time.process_time() - c0
    return {"item": name, "status": OK, "mesh": data, "key": key.to_json(),
            "descriptor": descriptor, "vertices": int(len(mesh.V)), "faces": int(len(mesh.F)),
            "bits": int(key.bits), "scheme": key.scheme, "message": key.message,
            "worker": worker_name(), "error": None, **timings}


# --------------------------------------------------------------------------- scan
def describe_item(work: dict[str, Any]) -> dict[str, Any]:
    """Worker function, first stage of ``batch scan``: the suspect's shape descriptor.

    ``work``: ``item``, ``data``. Returns ``status``, ``descriptor`` ((D,) float32),
    ``vertices``, timings, or a failed row.
    """
    from meshmark.registry.identify import mesh_descriptor

    t0 = time.perf_counter()
    name = work["item"]
    timings: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="meshmark-batch-") as tmp, _worker_env():
        names = {str(Path(tmp) / Path(name).name): name}
        try:
            mesh = _parse(Path(tmp), name, work["data"])
            timings["parse_s"] = time.perf_counter() - t0
            t1 = time.perf_counter()
            desc = mesh_descriptor(mesh.V, mesh.F)
            timings["describe_s"] = time.perf_counter() - t1
        except Exception as exc:
            timings["total_s"] = time.perf_counter() - t0
            return _failed(name, exc, names, timings)
    timings["total_s"] = time.perf_counter() - t0
    return {"item": name, "status": OK, "descriptor": desc, "vertices": int(len(mesh.V)),
            "worker": worker_name(), **timings}


class ShippedRegistry:
    """What :func:`~meshmark.registry.identify.verify_candidates` reads of a registry
    (``ranking``, ``get``, ``key_json``), over the candidates the client shipped.

    The registry itself stays with the client (SQLite, one writer, no shared disk); the
    client ranks the entries by the suspect's descriptor and ships the candidates
    (:func:`meshmark.registry.identify.candidate_count` of them) with their keys and the
    bytes of their stored originals, which this object has written to ``folder``.
    ``ranking`` returns the client's ranking whatever descriptor it is given.
    """

    def __init__(self, folder: Path, entries: list[dict[str, Any]], distances: list[float],
                 keys: list[str], originals: Mapping[str, bytes]) -> None:
        from meshmark.registry import Entry

        self.root = folder
        self._entries: dict[int, Any] = {}
        self._keys: dict[int, str] = {}
        self.paths: dict[str, str] = {}  # worker path -> the client's stored path
        for doc, key in zip(entries, keys, strict=True):
            path = folder / f"{doc['sha256']}{doc['ext']}"
            if not path.exists() and doc["sha256"] in originals:
                path.write_bytes(originals[doc["sha256"]])  # else: "stored original missing"
            self.paths[str(path)] = str(doc["object_path"])
            entry = Entry(**{**doc, "object_path": path})
            self._entries[entry.id] = entry
            self._keys[entry.id] = key
        self._ids = np.array([doc["id"] for doc in entries], dtype=np.int64)
        self._d = np.asarray(distances, dtype=np.float64)

    def ranking(self, descriptor: np.ndarray, *, descriptor_version: int,
                distance: Any) -> tuple[np.ndarray, np.ndarray]:
        return self._ids, self._d

    def get(self, entry_id: int) -> Any:
        return self._entries[int(entry_id)]

    def key_json(self, entry_id: int) -> str:
        return self._keys[int(entry_id)]


def scan_item(work: dict[str, Any]) -> dict[str, Any]:
    """Worker function, second stage of ``batch scan``: verify the suspect against its
    candidates, exactly as ``verify SUSPECT --registry`` does
    (:func:`meshmark.registry.identify.verify_candidates`: re-ranked by registration
    residual, verified in that order until one reads present, at most
    ``max_candidates``).

    ``work``: ``item``, ``data`` (suspect bytes), ``entries`` (the candidates' entries as
    dicts), ``distances``, ``keys`` (their key texts), ``originals`` (stored original
    bytes by SHA-256; per-customer copies share one), ``max_candidates``, ``rule``
    (``threshold``, ``max_false_positive``). Returns the verdict fields, ``original``
    (entry name or ``None``), ``original_id``, ``reason``, ``candidates``, ``untried``,
    ``tried`` (the attempts) and timings, or a failed row.
    """
    from meshmark.registry.identify import verify_candidates

    t0 = time.perf_counter()
    name = work["item"]
    timings: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="meshmark-batch-") as tmp, _worker_env():
        names = {str(Path(tmp) / "suspect" / Path(name).name): name}
        try:
            suspect = _parse(Path(tmp) / "suspect", name, work["data"])
            folder = Path(tmp) / "originals"
            folder.mkdir()
            reg = ShippedRegistry(folder, work["entries"], work["distances"], work["keys"],
                                  work["originals"])
            names.update(reg.paths)
            timings["parse_s"] = time.perf_counter() - t0
            t1 = time.perf_counter()
            outcome = verify_candidates(suspect.V, suspect.F, reg, load=_load,
                                        verify=_verify_with(work["rule"]),
                                        max_candidates=int(work["max_candidates"]))
            timings["compute_s"] = time.perf_counter() - t1
        except Exception as exc:
            timings["total_s"] = time.perf_counter() - t0
            return _failed(name, exc, names, timings)
        doc = outcome.to_dict()
        tried = doc["tried"]
        for attempt in tried:  # errors name the client's stored originals
            if attempt.get("error"):
                attempt["error"] = one_line(MeshmarkError(attempt["error"]), names)
    timings["total_s"] = time.perf_counter() - t0
    match = outcome.match
    return {"item": name, "status": OK, "vertices": int(len(suspect.V)),
            "worker": worker_name(), "error": None, **verdict_fields(outcome.result),
            "original": match.entry.name if match else None,
            "original_id": match.entry.id if match else None,
            "reason": doc["reason"], "candidates": doc["candidates"],
            "untried": doc["untried"], "tried": tried, **timings}


# --------------------------------------------------------------------------- verify
def verify_item(work: dict[str, Any]) -> dict[str, Any]:
    """Worker function of ``batch verify``: one (original, suspect, key) row.

    ``work``: ``item``, ``original``/``suspect`` (file names), ``original_data``,
    ``suspect_data`` (bytes), ``key`` (JSON text), ``rule`` (``threshold``,
    ``max_false_positive``). Returns the verdict fields and timings, or a failed row.
    """
    import meshmark

    t0 = time.perf_counter()
    name = work["item"]
    timings: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="meshmark-batch-") as tmp, _worker_env():
        a, b = Path(tmp) / "a", Path(tmp) / "b"
        names = {str(a / Path(work["original"]).name): work["original"],
                 str(b / Path(work["suspect"]).name): work["suspect"]}
        try:
            key = meshmark.Key.from_json(work["key"])
            orig = _parse(a, work["original"], work["original_data"])
            susp = _parse(b, work["suspect"], work["suspect_data"])
            timings["parse_s"] = time.perf_counter() - t0
            t1 = time.perf_counter()
            result = _verify_with(work["rule"])(orig.V, orig.F, susp.V, susp.F, key)
            timings["compute_s"] = time.perf_counter() - t1
        except Exception as exc:
            timings["total_s"] = time.perf_counter() - t0
            return _failed(name, exc, names, timings)
    timings["total_s"] = time.perf_counter() - t0
    return {"item": name, "status": OK, "vertices": int(len(susp.V)), "worker": worker_name(),
            "error": None, **verdict_fields(result), **timings}
