"""Running a batch on Dask: the client (a local cluster or an existing scheduler), the
submission loop (a bounded window of tasks in flight, follow-up tasks, failed tasks as
rows) and the progress bar."""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from meshlab_filters.batch.workers import FAILED, one_line
from meshmark.errors import MeshmarkError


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
        raise MeshmarkError(f"cannot start Dask: {one_line(exc)}") from None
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
                      "error": f"task failed on the cluster: {one_line(exc)}"}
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
