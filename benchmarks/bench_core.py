"""Embed and verify wall time against the LAPACK floor, peak memory, file I/O (issue 13).

    .venv/bin/python benchmarks/bench_core.py [--models cow stanford-bunny igea igea-sub2]
        [--jobs 1 2] [--scheme S] [--floor-fraction 1.0]

Each (model, jobs) runs in a fresh child process, so its peak resident memory
(ru_maxrss) is its own. In the child, in this order:

* load: ``load_mesh`` of the file (s);
* floor: the eigen-solves embedding cannot avoid — for each sub-mesh (same METIS
  partition as embed), scipy ``eigh(L, subset_by_index=[0, r], driver="evr")`` with r the
  band size, on one BLAS thread, summed and divided by the cores this process may use.
  ``--floor-fraction f`` times every (1/f)-th sub-mesh only and scales the sum up (for
  the multi-million-vertex models);
* parallel floor: the same solves (and their Laplacians) on all cores at once — what the
  solves alone cost when they share the machine (``parallel_floor``);
* embed and verify (unattacked copy) with ``jobs`` threads (s), peak RSS after each;
* cached verify (unless ``--no-cache``): the original's bases solved and written with
  ``meshmark.bases_cache`` (what ``registry register`` stores), read back, and the verify
  repeated with them (s, file MB) — the repeat verify of ``verify --registry``;
* save: ``save_mesh_like`` of the watermarked copy (the CLI's writer) into the
  git-ignored ``benchmarks/.cache`` (s), removed afterwards.

Ratios (embed / floor, verify / floor) are taken inside one child, so that a load change
between children does not enter them; the 1-minute load average before and after each
child is printed with it. ``igea-sub2`` / ``igea-sub3`` are igea subdivided twice / three
times with pymeshlab's ``meshing_surface_subdivision_midpoint`` (threshold 0 %), made once
and cached as binary PLY in ``benchmarks/.cache``; ``ogre-sub2`` (ogre twice, 994,957
vertices) is the issue's million-vertex mesh.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MESHES = ROOT.parent / "shared" / "meshes"
CACHE = ROOT / "benchmarks" / ".cache"
MODELS = {
    "cow": MESHES / "cow.obj",
    "stanford-bunny": MESHES / "stanford-bunny.obj",
    "venus-original": MESHES / "venus-original.off",
    "igea": MESHES / "igea.ply",
    "igea-sub2": CACHE / "igea-sub2.ply",
    "igea-sub3": CACHE / "igea-sub3.ply",
    "ogre-sub2": CACHE / "ogre-sub2.ply",
}
#: name: (shared source mesh, midpoint subdivision iterations). ogre-sub2 is the issue's
#: "1 M vertices" (62,194 × ~16 = 994,957 vertices).
SUBDIVIDED = {"igea-sub2": ("igea.ply", 2), "igea-sub3": ("igea.ply", 3),
              "ogre-sub2": ("ogre.obj", 2)}


def model_path(name: str) -> Path:
    """The model's file; the subdivided models are generated on first use."""
    path = MODELS[name]
    if name in SUBDIVIDED and not path.exists():
        import pymeshlab

        CACHE.mkdir(parents=True, exist_ok=True)
        ms = pymeshlab.MeshSet()
        source, iterations = SUBDIVIDED[name]
        ms.load_new_mesh(str(MESHES / source))
        ms.meshing_surface_subdivision_midpoint(iterations=iterations,
                                                threshold=pymeshlab.PercentageValue(0))
        tmp = path.with_suffix(".tmp.ply")
        ms.save_current_mesh(str(tmp), binary=True, save_vertex_normal=False,
                             save_vertex_color=False, save_face_color=False)
        tmp.replace(path)
    return path


def cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def floor_problems(V, F, seed: int, scheme: str, fraction: float
                   ) -> tuple[list, list, list[int], dict[int, int | None]]:
    """The sub-meshes the floor times: (vertices, edges, picked indices, band size of
    each picked one — None for the full-spectrum baselines), with the embed's METIS
    partition; every (1/fraction)-th sub-mesh is picked."""
    from meshmark.defaults import DEFAULT_BAND, DEFAULT_PATCH_SIZE
    from meshmark.mesh import unique_edges
    from meshmark.partition import partition_vertices, submesh_edges, submesh_vertices
    from meshmark.schemes import band_count, get_scheme

    sch = get_scheme(scheme)
    labels = partition_vertices(F, len(V), patch_size=DEFAULT_PATCH_SIZE, seed=seed,
                                V_for_fallback=V)
    edges = submesh_edges(unique_edges(F), labels)
    verts = submesh_vertices(labels)
    picked = list(range(0, len(verts), max(1, int(round(1.0 / fraction)))))
    counts = {}
    for p in picked:
        r = band_count(sch, len(verts[p]), DEFAULT_BAND)
        counts[p] = None if r is None or r + 1 >= len(verts[p]) else r
    return verts, edges, picked, counts


def lapack_floor(V, F, seed: int, scheme: str, fraction: float) -> tuple[float, float, int]:
    """(floor s, floor CPU s, sub-meshes): the partial band solves on one BLAS thread,
    wall time / cores, and their CPU time (not divided)."""
    import numpy as np
    import scipy.linalg
    from threadpoolctl import threadpool_limits

    from meshmark.partition import local_laplacian

    verts, edges, picked, counts = floor_problems(V, F, seed, scheme, fraction)
    total = cpu = 0.0
    with threadpool_limits(limits=1):
        for p in picked:
            L = local_laplacian(verts[p], edges[p])
            t, c = time.perf_counter(), time.process_time()
            if counts[p] is None:  # full-spectrum baselines: the full solve
                np.linalg.eigh(L)
            else:
                scipy.linalg.eigh(L, subset_by_index=[0, counts[p]], driver="evr")
            total += time.perf_counter() - t
            cpu += time.process_time() - c
    scale = len(verts) / len(picked)
    return total * scale / cores(), cpu * scale, len(verts)


def parallel_floor(V, F, seed: int, scheme: str, fraction: float) -> float:
    """The same solves as ``lapack_floor`` run on ``cores()`` threads at once (s, scaled).

    Through the core's GIL-free ``dsyevr`` route (bitwise scipy's), Laplacians built
    inside the timed tasks: the wall time of the solves alone when they share the
    machine's cores. On a shared host two threads do not run twice as fast as one
    (0.77–0.95 on this 2-vCPU machine), which the issue's floor (one-thread total /
    cores) ignores. NaN for the full-spectrum baselines.
    """
    from concurrent.futures import ThreadPoolExecutor

    from threadpoolctl import threadpool_limits

    from meshmark.partition import local_laplacian
    from meshmark.spectral import _partial_evr

    verts, edges, picked, counts = floor_problems(V, F, seed, scheme, fraction)
    if any(r is None for r in counts.values()):
        return float("nan")

    def solve(p: int) -> None:
        _partial_evr(local_laplacian(verts[p], edges[p]), counts[p] + 1)

    with threadpool_limits(limits=1), ThreadPoolExecutor(cores()) as pool:
        t = time.perf_counter()
        list(pool.map(solve, picked))
        total = time.perf_counter() - t
    return total * len(verts) / len(picked)


def run_one(name: str, scheme: str, jobs: int, fraction: float, with_cache: bool) -> dict:
    import meshmark
    from meshlab_filters.io import load_mesh, save_mesh_like

    path = model_path(name)
    load_before = os.getloadavg()[0]
    t = time.perf_counter()
    mesh = load_mesh(path)
    t_load = time.perf_counter() - t
    floor, floor_cpu, P = lapack_floor(mesh.V, mesh.F, 1, scheme, fraction)
    floor_parallel = parallel_floor(mesh.V, mesh.F, 1, scheme, fraction)
    t, c = time.perf_counter(), time.process_time()
    V_w, key = meshmark.embed(mesh.V, mesh.F, seed=1, scheme=scheme, jobs=jobs)
    t_embed, c_embed = time.perf_counter() - t, time.process_time() - c
    peak_embed = peak_mib()
    t, c = time.perf_counter(), time.process_time()
    r = meshmark.verify(mesh.V, mesh.F, V_w, mesh.F, key, jobs=jobs)
    t_verify, c_verify = time.perf_counter() - t, time.process_time() - c
    peak_verify = peak_mib()
    cached = cached_verify(mesh, V_w, key, jobs, name) if with_cache else {}
    out = CACHE / f"bench-out-{name}{path.suffix}"
    CACHE.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    save_mesh_like(mesh, V_w, out, force=True)
    t_save = time.perf_counter() - t
    size_mb = out.stat().st_size / 1e6
    out.unlink()
    assert key.n_patches == P
    return {"model": name, "vertices": len(mesh.V), "patches": P, "jobs": jobs,
            "load_s": t_load, "save_s": t_save, "file_mb": size_mb, "floor_s": floor,
            "floor_parallel_s": floor_parallel,
            "floor_cpu_s": floor_cpu, "embed_cpu_s": c_embed, "verify_cpu_s": c_verify,
            "embed_s": t_embed, "verify_s": t_verify, "peak_embed_mib": peak_embed,
            "peak_mib": peak_verify, "correlation": r.correlation, "present": r.present,
            "statistic": r.statistic, **cached, "load_avg": [load_before, os.getloadavg()[0]]}


def cached_verify(mesh, V_w, key, jobs: int, name: str) -> dict:
    """Verify again with the original's bases read from a cache file (``bases_cache``).

    Times the solve-and-write of the cache (what ``registry register`` adds), then the
    read of the file plus the verify that uses it; checks the result is the uncached one.
    """
    import meshmark
    from meshmark.bases_cache import original_bases, read_bases, write_bases

    CACHE.mkdir(parents=True, exist_ok=True)
    path = CACHE / f"bench-bases-{name}.npz"
    t = time.perf_counter()
    bases = original_bases(mesh.V, mesh.F, key, jobs=jobs)
    write_bases(path, bases, key_digest="bench")
    t_store = time.perf_counter() - t
    del bases
    size_mb = path.stat().st_size / 1e6
    t = time.perf_counter()
    bases = read_bases(path, key_digest="bench")
    t_read = time.perf_counter() - t
    assert bases is not None
    t = time.perf_counter()
    r = meshmark.verify(mesh.V, mesh.F, V_w, mesh.F, key, jobs=jobs, bases=bases)
    t_verify = time.perf_counter() - t
    path.unlink()
    assert r.present
    return {"cache_store_s": t_store, "cache_read_s": t_read, "cached_verify_s": t_verify,
            "cache_mb": size_mb, "cached_statistic": r.statistic}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=["cow", "stanford-bunny", "igea"],
                        choices=list(MODELS))
    parser.add_argument("--jobs", nargs="+", type=int, default=[cores()],
                        help="thread counts to run, each in its own child (default: all cores)")
    parser.add_argument("--scheme", default="meshmark")
    parser.add_argument("--floor-fraction", type=float, default=1.0)
    parser.add_argument("--no-cache", action="store_true",
                        help="skip the cached verify (it writes ~400 bytes per vertex)")
    parser.add_argument("--one", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(run_one(args.one, args.scheme, args.jobs[0], args.floor_fraction,
                                 not args.no_cache)))
        return
    rows = []
    for name in args.models:
        model_path(name)  # generate outside the timed child
        for jobs in args.jobs:
            cmd = [sys.executable, __file__, "--one", name, "--scheme", args.scheme,
                   "--jobs", str(jobs), "--floor-fraction", str(args.floor_fraction)]
            cmd += ["--no-cache"] if args.no_cache else []
            out = subprocess.run(cmd, capture_output=True, text=True, check=True)
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    print(f"scheme {args.scheme}; python {sys.version.split()[0]}; {cores()} cores; "
          f"floor fraction {args.floor_fraction}")
    print("| model | vertices | sub-meshes | jobs | load s | save s | floor s | embed s | "
          "verify s | embed / floor | verify / floor | peak MiB (embed / verify) | corr | "
          "load avg (before → after) |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    rest = []
    for r in rows:
        print(f"| {r['model']} | {r['vertices']:,} | {r['patches']} | {r['jobs']} | "
              f"{r['load_s']:.2f} | {r['save_s']:.2f} | {r['floor_s']:.2f} | "
              f"{r['embed_s']:.2f} | {r['verify_s']:.2f} | "
              f"{r['embed_s'] / r['floor_s']:.2f}× | {r['verify_s'] / r['floor_s']:.2f}× | "
              f"{r['peak_embed_mib']:.0f} / {r['peak_mib']:.0f} | {r['correlation']:.3f} | "
              f"{r['load_avg'][0]:.1f} → {r['load_avg'][1]:.1f} |")
        rest.append(r)
    # CPU seconds hardly depend on how many cores the process was given: on a shared
    # machine these ratios show the overhead beyond the solves, and cores used = CPU / wall
    print()
    print("| model | jobs | floor CPU s | embed CPU s | verify CPU s | embed CPU / floor CPU | "
          "verify CPU / floor CPU | cores used (embed / verify) | file MB |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rest:
        print(f"| {r['model']} | {r['jobs']} | {r['floor_cpu_s']:.2f} | {r['embed_cpu_s']:.2f} | "
              f"{r['verify_cpu_s']:.2f} | {r['embed_cpu_s'] / r['floor_cpu_s']:.2f}× | "
              f"{r['verify_cpu_s'] / r['floor_cpu_s']:.2f}× | "
              f"{r['embed_cpu_s'] / r['embed_s']:.2f} / {r['verify_cpu_s'] / r['verify_s']:.2f} | "
              f"{r['file_mb']:.1f} |")
    # the solves alone on all cores (``parallel_floor``; Laplacian assembly included)
    print()
    print("| model | jobs | floor s | parallel floor s | parallel efficiency | embed / "
          "parallel floor | verify / parallel floor |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for r in rest:
        fp = r.get("floor_parallel_s", float("nan"))
        print(f"| {r['model']} | {r['jobs']} | {r['floor_s']:.2f} | {fp:.2f} | "
              f"{r['floor_s'] / fp:.2f} | {r['embed_s'] / fp:.2f}× | "
              f"{r['verify_s'] / fp:.2f}× |")
    cached = [r for r in rows if "cached_verify_s" in r]
    if cached:
        # a repeat verify through the registry: read the cache + verify without solves
        print()
        print("| model | jobs | verify s | cache read s | cached verify s | (read + cached) / "
              "verify | cache MB | solve + write cache s | same statistic |")
        print("|---|---:|---:|---:|---:|---:|---:|---:|---|")
        for r in cached:
            total = r["cache_read_s"] + r["cached_verify_s"]
            print(f"| {r['model']} | {r['jobs']} | {r['verify_s']:.2f} | "
                  f"{r['cache_read_s']:.2f} | {r['cached_verify_s']:.2f} | "
                  f"{total / r['verify_s']:.2f}× | {r['cache_mb']:.0f} | "
                  f"{r['cache_store_s']:.2f} | {r['cached_statistic'] == r['statistic']} |")


if __name__ == "__main__":
    main()
