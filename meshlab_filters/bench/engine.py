"""Benchmark engine: calibrated embeddings, cached cells, a 2-process pool, a progress bar.

A *calibration* fixes one scheme's strength on one model so that its MRMS meets the
common budget (``embed_within_budget``) and records the embedding's distortion (MRMS,
the paper's D and G, MSDM2). A *cell* is one verification: (scheme, model, attack,
level, attack seed) at the calibrated strength, optionally of the unwatermarked original
or with a wrong key as well. Both are pure functions of their spec and of the code, so
their results are cached, one JSON line each, under a key hashing the spec and
:func:`code_version` (the source of ``meshmark`` and of the attack / distance modules):
an interrupted run restarts where it stopped, and any change to the core recomputes.

Workers are spawned processes (BLAS limited to one thread each: on two cores, threaded
eigen-solvers in two processes slow every verification down ~10×); each loads and
embeds its meshes itself, memoised per process.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import hashlib
import importlib
import inspect
import json
import multiprocessing
import os
import pkgutil
import sys
import time
import traceback
from collections.abc import Callable, Iterable
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from meshmark.defaults import DEFAULT_THRESHOLD

#: Bump when the meaning of a cell's result changes (forces recomputation).
CELL_FORMAT = 2  # 2: the calibrated verdict (present) beside the paper rule's
#: Seed offset of the "wrong key" (another owner's key for the same model).
WRONG_KEY_OFFSET = 7919
#: Label of the adaptive-strength variant of the meshmark scheme.
ADAPTIVE = "meshmark-adaptive"
#: Label of the meshmark scheme without its tangential part (tangent = 0).
NORMAL_ONLY = "meshmark-normal"
#: Label of the meshmark scheme carrying :data:`MESSAGE_100` instead of 32 bits.
MESSAGE = "meshmark-message"
#: The 100-character message of the message-payload rows (issue 11): 1,644 coded bits
#: after the CRC and the rate-1/2 convolutional code.
MESSAGE_100 = ("(c) 2026 ACME Studio - licence 4471-BX - asset 00917 - "
               "contact owner@acme.example - meshmark v1 ....")
#: Modules outside the core whose source changes the results.
_EXTRA_SOURCES = ("attacks.py", "budget.py", "distance.py", "io.py", "bench/models.py")
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


# --------------------------------------------------------------------------- specs


@dataclasses.dataclass(frozen=True)
class Calibration:
    """Strength search for one scheme on one model at an MRMS budget (% of diagonal)."""

    scheme: str
    model: str
    budget: float
    embed_seed: int = 1


@dataclasses.dataclass(frozen=True)
class Cell:
    """One verification of the benchmark.

    ``mark`` "true": the watermarked mesh is attacked and read with its key; "none": the
    *unwatermarked* original is attacked and read with the key (a false-positive probe).
    ``wrong_key``: also read the suspect with another owner's key. ``attack`` None: no
    attack. ``level`` is JSON data (number, text, [a, b] or None).
    """

    scheme: str
    model: str
    attack: str | None
    level: Any
    strength: float
    seed: int = 0
    embed_seed: int = 1
    mark: str = "true"
    wrong_key: bool = False
    responses: bool = False
    measure_mrms: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.level, list):  # pair levels: hashable inside the cell
            object.__setattr__(self, "level", tuple(self.level))


def spec_dict(spec: Calibration | Cell) -> dict[str, Any]:
    """JSON-safe dict of a spec, with its type."""
    d = dataclasses.asdict(spec)
    if isinstance(d.get("level"), tuple):
        d["level"] = list(d["level"])
    d["type"] = type(spec).__name__
    return d


def spec_key(spec: Calibration | Cell, version: str) -> str:
    """Cache key: hash of the spec and the code version."""
    return _dict_key(spec_dict(spec), version)


def _dict_key(spec: dict[str, Any], version: str) -> str:
    text = json.dumps(spec, sort_keys=True) + "|" + version
    return hashlib.sha256(text.encode()).hexdigest()[:24]


# --------------------------------------------------------------------------- code version


def import_core() -> None:
    """Import every ``meshmark`` module now (the core imports some lazily)."""
    import meshmark

    for info in pkgutil.walk_packages(meshmark.__path__, "meshmark."):
        importlib.import_module(info.name)


def code_version() -> str:
    """Hash of the sources that decide a result: ``meshmark`` (core/**/*.py), the MeshLab
    attacks, the budget search, distances, the loader, and :data:`CELL_FORMAT`."""
    import meshmark

    core = Path(meshmark.__file__).parent
    side = Path(__file__).resolve().parents[1]
    files = [(f.relative_to(core).as_posix(), f) for f in sorted(core.rglob("*.py"))
             if "__pycache__" not in f.parts]
    files += [(name, side / name) for name in _EXTRA_SOURCES]
    h = hashlib.sha256(f"cell-format-{CELL_FORMAT}".encode())
    for name, f in files:
        h.update(name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def adaptive_supported() -> bool:
    """Does ``meshmark.embed`` accept ``adaptive=True`` (per-sub-mesh strength)?"""
    import meshmark

    if "adaptive" not in inspect.signature(meshmark.embed).parameters:
        return False
    from meshlab_filters.bench.models import load_model

    V, F = load_model("cow")
    try:
        meshmark.embed(V, F, seed=1, adaptive=True)
    except Exception:  # noqa: BLE001 - any refusal means "not supported yet"
        return False
    return True


# --------------------------------------------------------------------------- cache


class ResultCache:
    """Results by key, one JSON line per entry appended to ``path`` (resumable)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.entries: dict[str, dict[str, Any]] = {}
        self.latest: dict[str, dict[str, Any]] = {}  # by spec alone, any code version
        if self.path.exists():
            for line in self.path.read_text().splitlines():
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:
                    continue  # a line cut short by an interrupted run
                if isinstance(row, dict) and "key" in row and "result" in row:
                    self.entries[row["key"]] = row["result"]
                    if isinstance(row.get("spec"), dict):
                        self.latest[_dict_key(row["spec"], "")] = row["result"]

    def get(self, key: str) -> dict[str, Any] | None:
        return self.entries.get(key)

    def get_latest(self, spec: Calibration | Cell) -> dict[str, Any] | None:
        """The last result recorded for ``spec`` under any code version."""
        return self.latest.get(_dict_key(spec_dict(spec), ""))

    def put(self, key: str, spec: dict[str, Any], result: dict[str, Any]) -> None:
        self.entries[key] = result
        self.latest[_dict_key(spec, "")] = result
        with self.path.open("a") as fh:
            fh.write(json.dumps({"key": key, "spec": spec, "result": result}) + "\n")
            fh.flush()


# --------------------------------------------------------------------------- progress


class ProgressBar:
    """Progress on stderr: a redrawn bar on a terminal, else a line every ~10 %."""

    def __init__(self, total: int, label: str, stream: Any = None) -> None:
        self.total, self.label = total, label
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.start = time.monotonic()
        self.last_step = -1

    def update(self, done: int) -> None:
        elapsed = time.monotonic() - self.start
        eta = elapsed / done * (self.total - done) if done else 0.0
        width = 30
        filled = int(width * done / max(self.total, 1))
        text = (f"{self.label} [{'#' * filled}{'.' * (width - filled)}] {done}/{self.total}"
                f"  {elapsed:6.0f}s elapsed, eta {eta:5.0f}s")
        step = int(10 * done / max(self.total, 1))
        if self.tty:
            self.stream.write("\r" + text + ("\n" if done >= self.total else ""))
        elif step != self.last_step or done >= self.total:
            self.stream.write(text + "\n")
        self.last_step = step
        self.stream.flush()


# --------------------------------------------------------------------------- workers


def scheme_options(label: str) -> dict[str, Any]:
    """embed() options of a scheme label (``meshmark-adaptive`` = meshmark, adaptive=True;
    ``meshmark-normal`` = meshmark, tangent=0; ``meshmark-message`` = meshmark carrying
    :data:`MESSAGE_100`)."""
    if label == ADAPTIVE:
        return {"scheme": "meshmark", "adaptive": True}
    if label == NORMAL_ONLY:
        return {"scheme": "meshmark", "tangent": 0.0}
    if label == MESSAGE:
        return {"scheme": "meshmark", "message": MESSAGE_100}
    return {"scheme": label}


@lru_cache(maxsize=6)
def embedding(label: str, model: str, embed_seed: int, strength: float):
    """(V_w, key) of a model for one scheme at a strength; memoised per process."""
    import meshmark
    from meshlab_filters.bench.models import load_model

    V, F = load_model(model)
    return meshmark.embed(V, F, seed=embed_seed, strength=strength, **scheme_options(label))


#: The code version this process runs (set by the pool initialiser).
_VERSION: list[str] = [""]


def _init_worker() -> None:
    """Pool initialiser: one BLAS thread, every core module imported, version noted."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    import_core()
    _VERSION[0] = code_version()


def run_calibration(c: Calibration) -> dict[str, Any]:
    """Calibrate one (scheme, model): strength at the budget, and the distortion."""
    from meshlab_filters.bench.models import load_model
    from meshlab_filters.budget import embed_within_budget
    from meshmark.evaluation.metrics import diffusion_error, laplacian_error
    from meshmark.evaluation.msdm2 import msdm2

    t0 = time.perf_counter()
    try:
        V, F = load_model(c.model)
        V_w, key, achieved = embed_within_budget(V, F, c.budget, seed=c.embed_seed,
                                                 **scheme_options(c.scheme))
        t1 = time.perf_counter()
        return {
            "strength": float(key.strength), "mrms": float(achieved),
            "D": float(diffusion_error(V, V_w, F)), "G": float(laplacian_error(V, V_w, F)),
            "msdm2": float(msdm2(V, F, V_w, F)),
            "vertices": int(len(V)), "faces": int(len(F)), "bits": int(key.bits),
            "t_embed": t1 - t0, "t_total": time.perf_counter() - t0, "version": _VERSION[0],
        }
    except Exception as exc:  # noqa: BLE001 - reported, the bench goes on without it
        return {"error": f"{type(exc).__name__}: {exc}", "version": _VERSION[0]}


def run_cell(cell: Cell) -> dict[str, Any]:
    """Attack and verify one cell; errors are reported in the result, not raised."""
    import meshmark
    from meshlab_filters.attacks import run_attack
    from meshlab_filters.bench.models import load_model

    out: dict[str, Any] = {"version": _VERSION[0]}
    try:
        V, F = load_model(cell.model)
        V_w, key = embedding(cell.scheme, cell.model, cell.embed_seed, cell.strength)
        host = V_w if cell.mark == "true" else V
        t0 = time.perf_counter()
        level = tuple(cell.level) if isinstance(cell.level, list) else cell.level
        Vs, Fs = (host, F) if cell.attack is None else run_attack(
            cell.attack, host, F, level, seed=cell.seed)
        t1 = time.perf_counter()
        r = meshmark.verify(V, F, Vs, Fs, key)
        t2 = time.perf_counter()
        out.update(
            correlation=float(r.correlation), bit_errors=int(r.bit_errors), bits=int(r.bits),
            ber=r.bit_errors / r.bits, present=bool(r.present),
            present_paper=bool(r.correlation >= DEFAULT_THRESHOLD),
            statistic=float(r.statistic), log10_false_alarm=float(r.log10_false_alarm),
            fpp=float(r.false_positive_probability), missing=float(r.missing_fraction),
            response_max=float(np.max(r.responses)) if len(r.responses) else 0.0,
            suspect_vertices=int(len(Vs)), suspect_faces=int(len(Fs)),
            t_attack=t1 - t0, t_verify=t2 - t1, message_ok=r.message_crc_ok,
        )
        if cell.responses:
            out["responses"] = [round(float(x), 4) for x in r.responses]
        if cell.wrong_key:
            _, other = embedding(cell.scheme, cell.model, cell.embed_seed + WRONG_KEY_OFFSET,
                                 cell.strength)
            r2 = meshmark.verify(V, F, Vs, Fs, other)
            out.update(wrong_correlation=float(r2.correlation), wrong_present=bool(r2.present),
                       wrong_log10_false_alarm=float(r2.log10_false_alarm))
        if cell.measure_mrms:
            from meshlab_filters.distance import mrms

            out["mrms"] = float(mrms(V, F, V_w, F))
    except Exception as exc:  # noqa: BLE001 - one failing cell must not stop the bench
        out["error"] = f"{type(exc).__name__}: {exc}"
        out["traceback"] = traceback.format_exc(limit=3)
    return out


# --------------------------------------------------------------------------- runner


def run_specs(specs: Iterable[Calibration | Cell], cache: ResultCache, *, version: str,
              workers: int = 2, label: str = "bench",
              worker_fn: Callable[[Any], dict[str, Any]] | None = None,
              compute: bool = True) -> tuple[dict[Any, dict[str, Any]], int]:
    """Results of every spec (cached or computed in ``workers`` processes).

    Returns ({spec: result}, number computed now). Specs are computed in the given
    order (group them by model and scheme so that the per-process memo hits).
    ``compute`` False: only what is cached, under any code version (the latest result
    of each spec: a report of a run still in progress, or of a run before a core change).
    """
    specs = list(dict.fromkeys(specs))
    results: dict[Any, dict[str, Any]] = {}
    todo = []
    for s in specs:
        hit = cache.get(spec_key(s, version)) if compute else cache.get_latest(s)
        if hit is not None:
            results[s] = hit
        else:
            todo.append(s)
    if not todo or not compute:
        return results, 0
    bar = ProgressBar(len(todo), f"{label}: {len(results)} cached, computing")
    bar.update(0)
    for var in _THREAD_VARS:
        os.environ[var] = "1"
    ctx = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(max(1, workers), mp_context=ctx,
                                initializer=_init_worker) as pool:
        futures = {}
        for s in todo:
            fn = worker_fn or (run_calibration if isinstance(s, Calibration) else run_cell)
            futures[pool.submit(fn, s)] = s
        for done, fut in enumerate(cf.as_completed(futures), 1):
            s = futures[fut]
            try:
                res = fut.result()
            except Exception as exc:  # noqa: BLE001 - a dead worker (e.g. out of memory)
                results[s] = {"error": f"worker failed: {type(exc).__name__}: {exc}"}
                bar.update(done)
                continue  # not cached: a re-run tries again
            results[s] = res
            # filed under the version the worker ran (the core may change mid-run)
            cache.put(spec_key(s, res.get("version") or version), spec_dict(s), res)
            bar.update(done)
    return results, len(todo)
