"""Batch throughput benchmark (issue 14): items per minute of ``batch embed`` on 1 and 2
local Dask workers.

    python benchmarks/bench_batch.py [--workers 1 2] [--repeat 3] [--register]
                                     [--models beetle.obj cow.obj ...]

The items are the ``--models`` of ``../shared/meshes`` listed ``--repeat`` times in a JSON
manifest (names ``r<i>/<model>``, so each is a separate item with its own key). For each
worker count a fresh ``LocalCluster`` is started (its start-up time is shown apart) and
the batch is run into a fresh temporary folder through the same engine as the command
line (:class:`meshlab_filters.batch.EmbedBatch`). ``--register`` also registers every
item in a temporary registry, which adds the registry's share: the descriptor rows on
the worker (``describe_s``) and the copy + insert on the client (inside ``write_s``).

Prints a table: wall time, items/minute, speed-up over the first row, and the per-item
costs summed from the report rows: worker embed / describe seconds per 1,000 vertices,
wall and CPU (``time.process_time`` in the worker: what the work costs whatever the
machine's load), the workers' CPU share of the wall time (1.0 = each worker had a core
to itself), and the client's write seconds per item. Exits 0.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from meshlab_filters import batch

MESHES = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"
DEFAULT_MODELS = ("beetle.obj", "cow.obj", "spot.obj", "block.off", "decimated-max.obj",
                  "homer.obj", "elephant.obj", "fandisk.obj")


def run_once(manifest: Path, workers: int, register: bool, root: Path) -> dict:
    """One batch on a fresh LocalCluster of ``workers`` processes; returns its numbers."""
    out = root / f"out-{workers}{'-reg' if register else ''}"
    items = batch.discover([manifest])
    options = batch.EmbedOptions()  # meshmark.defaults, as `meshmark batch embed`
    rows: list[dict] = []
    job = batch.EmbedBatch(items, out, options, register=register,
                           registry=str(root / f"registry-{workers}") if register else None,
                           json_lines=True, quiet=True, emit=lambda s: rows.append(json.loads(s)))
    plan = job.plan()
    t0 = time.perf_counter()
    with batch.dask_client(workers, None) as client:
        t1 = time.perf_counter()
        job.run(client, plan)
        t2 = time.perf_counter()
    ok = [r for r in rows if r["status"] == "ok"]
    vertices = sum(r["vertices"] for r in ok)
    return {"workers": workers, "items": len(rows), "ok": len(ok), "vertices": vertices,
            "startup_s": t1 - t0, "wall_s": t2 - t1,
            "embed_s": sum(r.get("embed_s", 0.0) for r in ok),
            "describe_s": sum(r.get("describe_s", 0.0) for r in ok),
            "embed_cpu_s": sum(r.get("embed_cpu_s", 0.0) for r in ok),
            "describe_cpu_s": sum(r.get("describe_cpu_s", 0.0) for r in ok),
            "cpu_s": sum(r.get("cpu_s", 0.0) for r in ok),
            "write_s": sum(r.get("write_s", 0.0) for r in ok)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--register", action="store_true")
    ap.add_argument("--models", nargs="+", default=list(DEFAULT_MODELS))
    ap.add_argument("--meshes", type=Path, default=MESHES)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-batch-") as tmp:
        root = Path(tmp)
        manifest = root / "items.json"
        manifest.write_text(json.dumps([
            {"path": str(args.meshes / m), "name": f"r{i}/{m}"}
            for i in range(args.repeat) for m in args.models]))
        results = [run_once(manifest, w, args.register, root) for w in args.workers]
    base = results[0]["items"] / results[0]["wall_s"]
    print(f"{len(args.models)} models x {args.repeat} = {results[0]['items']} items, "
          f"{results[0]['vertices']:,} vertices per run, register={args.register}, "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}")
    print("| workers | items | ok | startup s | wall s | items/min | speed-up | "
          "embed s / 1k V | embed CPU s / 1k V | describe s / 1k V | describe CPU s / 1k V "
          "| worker CPU / wall | client write s / item |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in results:
        rate = r["items"] / r["wall_s"]
        kv = r["vertices"] / 1000
        print(f"| {r['workers']} | {r['items']} | {r['ok']} | {r['startup_s']:.1f} | "
              f"{r['wall_s']:.1f} | {60 * rate:.1f} | {rate / base:.2f} | "
              f"{r['embed_s'] / kv:.3f} | {r['embed_cpu_s'] / kv:.3f} | "
              f"{r['describe_s'] / kv:.3f} | {r['describe_cpu_s'] / kv:.3f} | "
              f"{r['cpu_s'] / (r['workers'] * r['wall_s']):.2f} | "
              f"{r['write_s'] / max(r['ok'], 1):.3f} |")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
