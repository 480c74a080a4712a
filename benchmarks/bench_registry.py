"""Registry benchmark (issue 6): retrieval accuracy under SPEC §4 attacks, and timings.

    python benchmarks/bench_registry.py [--seeds 1 2] [--meshes DIR]

1. Registers the 20 shared meshes (``../shared/meshes``) in a temporary registry.
2. Attacks each with every SPEC §4 family at its middle level
   (``ATTACK_LEVELS[name][len // 2]``) for each seed, identifies the attacked copy and
   counts top-1 hits per family: by the descriptor alone, and after the registration
   re-ranking of the nearest candidates (``meshmark.registry.identify.rerank``, what
   ``identify`` and ``verify --registry`` do).
3. Times the descriptor of stanford-bunny, and ``identify`` among 1,000 entries
   (the 20 real ones plus synthetic perturbations of their descriptors).
Prints a table; exits 0.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from meshlab_filters.attacks import ATTACK_LEVELS, run_attack
from meshlab_filters.io import load_mesh
from meshmark.errors import MeshmarkError
from meshmark.registry import Registry
from meshmark.registry.descriptors import (
    BLOCKS,
    DESCRIPTOR_VERSION,
    N_BINS,
    augmented_descriptors,
    shape_descriptor,
)
from meshmark.registry.identify import RERANK_CANDIDATES, registry_distance, rerank

MESHES = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"
FAMILIES = ("noise", "smoothing", "quantization", "simplification", "subdivision",
            "similarity", "cropping", "reordering", "retopology")
EXTS = (".obj", ".off", ".ply", ".stl")


def middle_level(name: str):
    """The SPEC §4 middle level of an attack family."""
    levels = ATTACK_LEVELS[name]
    return levels[len(levels) // 2]


def perturbed(rows: np.ndarray, rng: np.random.Generator, sigma: float) -> np.ndarray:
    """A synthetic variation of (R, D) descriptor rows: log-normal bin noise, renormalised."""
    r = rows.reshape(len(rows), len(BLOCKS), N_BINS).astype(np.float64)
    r = r * rng.lognormal(0.0, sigma, size=r.shape)
    r /= np.maximum(r.sum(axis=2, keepdims=True), 1e-30)
    return r.reshape(rows.shape).astype(np.float32)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--meshes", type=Path, default=MESHES)
    ap.add_argument("--families", nargs="+", default=list(FAMILIES))
    args = ap.parse_args(argv)

    files = sorted(p for p in args.meshes.iterdir() if p.suffix.lower() in EXTS)
    meshes = {p.name: load_mesh(p) for p in files}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp, Registry(Path(tmp) / "reg") as reg:
        ids = {}
        t = time.perf_counter()
        for p in files:
            m = meshes[p.name]
            rows = augmented_descriptors(m.V, m.F)
            ids[reg.add(p, '{"benchmark": true}', rows, descriptor_version=DESCRIPTOR_VERSION,
                        n_vertices=len(m.V), n_faces=len(m.F)).id] = p.name
        t_register = time.perf_counter() - t
        print(f"registered {len(files)} meshes in {t_register:.1f} s", flush=True)

        originals: dict[Path, tuple[np.ndarray, np.ndarray]] = {}

        def load_original(path: Path) -> tuple[np.ndarray, np.ndarray]:
            if path not in originals:
                m = load_mesh(path)
                originals[path] = (np.asarray(m.V, np.float64), np.asarray(m.F, np.int64))
            return originals[path]

        hits = {f: 0 for f in args.families}
        hits_desc = {f: 0 for f in args.families}
        rerank_times: list[float] = []
        n_registered = 0
        trials = {f: 0 for f in args.families}
        misses: list[str] = []
        skipped: list[str] = []
        for p in files:
            m = meshes[p.name]
            for fam in args.families:
                for seed in args.seeds:
                    try:
                        Va, Fa = run_attack(fam, m.V, m.F, middle_level(fam), seed)
                    except MeshmarkError as exc:
                        skipped.append(f"{p.name} {fam} seed {seed}: {exc}")
                        continue
                    q = shape_descriptor(Va, Fa)
                    matches = reg.identify(q, descriptor_version=DESCRIPTOR_VERSION,
                                           distance=registry_distance, top=RERANK_CANDIDATES)
                    t = time.perf_counter()
                    ranked = rerank(Va, Fa, matches, load=load_original)
                    rerank_times.append(time.perf_counter() - t)
                    n_registered += sum(m.residual is not None for m in ranked)
                    trials[fam] += 1
                    hits_desc[fam] += ids[matches[0].entry.id] == p.name
                    best = ranked[0]
                    if ids[best.entry.id] == p.name:
                        hits[fam] += 1
                    else:
                        misses.append(f"{p.name} {fam} seed {seed} -> {ids[best.entry.id]}"
                                      f" (residuals {[m.residual for m in ranked]})")
            print(f"  {p.name}: done ({time.perf_counter() - t0:.0f} s)", flush=True)

        print("\nattack not applicable (not counted):\n  "
              + ("\n  ".join(skipped) if skipped else "none"))
        print("\nmisses:\n  " + ("\n  ".join(misses) if misses else "none"))
        print(f"\n{'family':16} {'level':>8} {'descriptor top-1':>17} {'re-ranked top-1':>17}")
        for fam in args.families:
            print(f"{fam:16} {middle_level(fam)!s:>8} {hits_desc[fam]:>4}/{trials[fam]:<4}"
                  f" {100.0 * hits_desc[fam] / trials[fam]:6.1f} % "
                  f"{hits[fam]:>4}/{trials[fam]:<4} {100.0 * hits[fam] / trials[fam]:6.1f} %")
        total, total_d, n = sum(hits.values()), sum(hits_desc.values()), sum(trials.values())
        print(f"{'all':16} {'':>8} {total_d:>4}/{n:<4} {100.0 * total_d / n:6.1f} % "
              f"{total:>4}/{n:<4} {100.0 * total / n:6.1f} %")
        rt = np.array(rerank_times)
        print(f"re-ranking: {n_registered} registrations for {int((rt > 0.01).sum())} of "
              f"{len(rt)} queries; per query median {np.median(rt):.2f} s,"
              f" mean {rt.mean():.2f} s, max {rt.max():.1f} s")

        # -- 1,000 entries --------------------------------------------------------------
        rng = np.random.default_rng(0)
        real = [reg.descriptor(i).reshape(-1, len(BLOCKS) * N_BINS) for i in ids]
        synthetic = [(f"synthetic-{k}", perturbed(real[k % len(real)], rng, 0.3))
                     for k in range(1000 - len(real))]
        reg.add_descriptors(synthetic, descriptor_version=DESCRIPTOR_VERSION)
        bunny = meshes["stanford-bunny.obj"]
        t = time.perf_counter()
        q = shape_descriptor(bunny.V, bunny.F)
        t_desc = time.perf_counter() - t
        times = []
        for _ in range(5):
            t = time.perf_counter()
            best = reg.identify(q, descriptor_version=DESCRIPTOR_VERSION,
                                distance=registry_distance, top=5)
            times.append(time.perf_counter() - t)
        print(f"\nentries: {len(reg)}; identify (after the descriptor): median "
              f"{1000 * np.median(times):.0f} ms, max {1000 * max(times):.0f} ms; "
              f"top-1 {best[0].entry.name}")
        print(f"descriptor of stanford-bunny ({len(bunny.V)} vertices): {t_desc:.2f} s")
        t = time.perf_counter()
        augmented_descriptors(bunny.V, bunny.F)
        print(f"registry rows of stanford-bunny (whole + {14 * 3} crops): "
              f"{time.perf_counter() - t:.2f} s")
    print(f"total time {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
