"""Per-sub-mesh work on several cores, each solve on one BLAS thread.

The eigen-solves of the sub-meshes are independent dense LAPACK calls of ~500×500. Run
one after the other with a multi-threaded BLAS, the bundled OpenBLAS spin-waits for its
helper threads whenever the cores are shared, and a 20 ms solve was measured at 1–2.4 s
under load (docs/BENCHMARKS.md). Running the solves side by side instead, on ``jobs``
threads with the BLAS held to one thread each (threadpoolctl), keeps every core busy
with useful work and leaves nothing to spin. LAPACK releases the GIL, so threads suffice.

Determinism: every solve runs on one BLAS thread whatever ``jobs`` is, so its result is
bitwise the same for every ``jobs``; results are yielded in sub-mesh order.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from typing import TypeVar

T = TypeVar("T")


def default_jobs() -> int:
    """The cores this process may run on (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not on Linux
        return max(1, os.cpu_count() or 1)


def resolve_jobs(jobs: int | None) -> int:
    """``jobs`` checked (an int ≥ 1), or ``default_jobs()`` for None."""
    if jobs is None:
        return default_jobs()
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs must be a whole number >= 1 (or None for all cores), got {jobs!r}")
    return jobs


def blas_control_available() -> bool:
    """True when threadpoolctl can be imported (a core dependency; a vendored copy of the
    core, as in the Blender extension, may lack it)."""
    try:
        import threadpoolctl  # noqa: F401
    except ImportError:
        return False
    return True


def solve_workers(jobs: int | None) -> int:
    """Threads to run the eigen-solves on: ``resolve_jobs(jobs)``, or 1 without
    threadpoolctl (several solves, each on an unlimited multi-threaded BLAS, would
    oversubscribe the cores)."""
    workers = resolve_jobs(jobs)
    return workers if blas_control_available() else 1


@contextmanager
def single_blas_thread() -> Iterator[None]:
    """Hold every BLAS/OpenMP library of the process to one thread; restore on exit.

    The limit is process-wide (threadpoolctl changes the libraries' global setting), so it
    also applies to whatever else the process runs meanwhile. Without threadpoolctl it
    does nothing.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        yield
        return
    with threadpool_limits(limits=1):
        yield


def ordered_map(fn: Callable[[int], T], count: int, jobs: int,
                window: int | None = None) -> Iterator[T]:
    """Yield fn(0), fn(1), …, fn(count − 1) in this order, computed on ``jobs`` threads.

    At most ``window`` results (default 2 × jobs) are computed ahead of the consumer, so
    memory holds O(jobs) results however large ``count`` is. jobs=1 calls fn in the
    caller's thread, one index after the other (no pool). Leaving the iteration early
    cancels what was not started yet.
    """
    if jobs <= 1 or count <= 1:
        for i in range(count):
            yield fn(i)
        return
    window = max(window or 2 * jobs, jobs)
    ex = ThreadPoolExecutor(max_workers=jobs, thread_name_prefix="meshmark")
    pending: deque[Future[T]] = deque()
    try:
        nxt = 0
        while nxt < count and len(pending) < window:
            pending.append(ex.submit(fn, nxt))
            nxt += 1
        while pending:
            result = pending.popleft().result()
            if nxt < count:
                pending.append(ex.submit(fn, nxt))
                nxt += 1
            yield result
    finally:
        ex.shutdown(wait=True, cancel_futures=True)
