"""Resampling combined with smoothing (issue 11 part 3): the yardstick.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/resample_smooth.py
        [--cases combo,table5,cow] [--cache /tmp/robust_cache] [--budget 0.02]

Every model is marked with the default scheme (``meshmark``, library defaults for bits
and band) at the strongest strength whose MRMS is ``--budget`` % of the bounding-box
diagonal (``embed_within_budget``, embedding seed 1, as the bench engine does), then:

* ``combo``: decimate to 50 % (``meshing_decimation_quadric_edge_collapse``), 3 steps
  of MeshLab's cotangent Laplacian (``apply_coord_laplacian_smoothing``), rotate and
  scale (``benchmarks/calibration.py: decimate_smooth_pose``) — every shared model;
* ``table5``: the paper's table 5 rows, ``smooth_then_simplify`` at each model's
  (iterations, rate) of ``PAPER_TABLE5`` (umbrella smoothing λ = 1, then quadric
  simplification), attack seed 0;
* ``cow``: cow at simplification 70 % and 90 % and re-topology (level 1);
* ``standard`` (not run by default): attacks that passed before, as a regression
  check — noise 0.3, smoothing 30, simplification 50, cropping 10 on cow and
  stanford-bunny.

Prints one Markdown row per case: T, log10 false-alarm bound, bit correlation, verdict
(calibrated, ≤ 1e-6), alignment method, verify seconds. Marked copies and attacked
suspects are cached as .npz (+ key JSON) under ``--cache``: the attacks are
deterministic, so a second run after a change of the reading re-runs verify only
(delete the cache when the embedding changes).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

import meshmark
from meshlab_filters.attacks import run_attack
from meshlab_filters.bench.models import PAPER_TABLE5, load_model
from meshlab_filters.budget import embed_within_budget

sys.path.insert(0, str(Path(__file__).resolve().parent))
from calibration import decimate_smooth_pose  # noqa: E402  (a sibling script)

Attack = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
# every shared model (../shared/meshes), smallest first
COMBO_MODELS = ("beetle", "block", "cow", "spot", "elephant", "homer", "fandisk",
                "decimated-max", "hand_closed", "plane_holes", "camel", "rocker-arm",
                "human_neutral", "camelhead", "armadillo", "stanford-bunny",
                "venus-original", "DRAGON_F", "ogre", "igea")
LIMIT_LOG10 = -6.0


def cases(groups: list[str]) -> list[tuple[str, str, str, Attack]]:
    """(group, model, label, attack) of every case asked for."""
    out: list[tuple[str, str, str, Attack]] = []
    if "combo" in groups:
        out += [("combo", m, "decimate 50 %, Laplacian ×3, rotate+scale",
                 decimate_smooth_pose) for m in COMBO_MODELS]
    if "table5" in groups:
        for m, (rate, it, *_) in PAPER_TABLE5.items():
            out.append(("table5", m, f"umbrella ×{it}, simplification {rate} %",
                        lambda V, F, it=it, rate=rate: run_attack(
                            "smooth_then_simplify", V, F, (it, rate), seed=0)))
    if "cow" in groups:
        for name, level in (("simplification", 70), ("simplification", 90),
                            ("retopology", 1.0)):
            out.append(("cow", "cow", f"{name} {level}",
                        lambda V, F, n=name, lv=level: run_attack(n, V, F, lv, seed=0)))
    if "standard" in groups:
        for m in ("cow", "stanford-bunny"):
            for name, level in (("noise", 0.3), ("smoothing", 30), ("simplification", 50),
                                ("cropping", 10)):
                out.append(("standard", m, f"{name} {level}",
                            lambda V, F, n=name, lv=level: run_attack(n, V, F, lv, seed=0)))
    return out


def marked(model: str, budget: float, cache: Path) -> tuple[np.ndarray, meshmark.Key, float]:
    """(V_w (m, 3), key, achieved MRMS %) of the model, from the cache when there."""
    npz, kj = cache / f"{model}_marked.npz", cache / f"{model}_key.json"
    if npz.exists() and kj.exists():
        d = np.load(npz)
        return d["V"], meshmark.Key.from_json(kj.read_text()), float(d["mrms"])
    V, F = load_model(model)
    V_w, key, mrms = embed_within_budget(V, F, budget, seed=1, scheme="meshmark")
    np.savez(npz, V=V_w, mrms=mrms)
    kj.write_text(key.to_json())
    return V_w, key, mrms


def suspect(model: str, label: str, V_w: np.ndarray, F: np.ndarray, attack: Attack,
            cache: Path) -> tuple[np.ndarray, np.ndarray]:
    """The attacked copy (V (n, 3), F (u, 3)), from the cache when there."""
    tag = "".join(c if c.isalnum() else "_" for c in label)
    npz = cache / f"{model}_{tag}.npz"
    if npz.exists():
        d = np.load(npz)
        return d["V"], d["F"]
    Vs, Fs = attack(V_w, F)
    np.savez(npz, V=Vs, F=Fs)
    return Vs, Fs


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", default="combo,table5,cow")
    p.add_argument("--models", default=None, help="only these models (comma-separated)")
    p.add_argument("--cache", type=Path, default=Path("/tmp/robust_cache"))
    p.add_argument("--budget", type=float, default=0.02, help="MRMS, %% of the diagonal")
    args = p.parse_args(argv)
    args.cache.mkdir(parents=True, exist_ok=True)
    only = None if args.models is None else set(args.models.split(","))
    print("| group | model | case | T | log10 FA | correlation | verdict | alignment "
          "| missing | verify s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    passed = total = 0
    for group, model, label, attack in cases(args.cases.split(",")):
        if only is not None and model not in only:
            continue
        V, F = load_model(model)
        V_w, key, _ = marked(model, args.budget, args.cache)
        Vs, Fs = suspect(model, label, V_w, F, attack, args.cache)
        t = time.perf_counter()
        r = meshmark.verify(V, F, Vs, Fs, key)
        dt = time.perf_counter() - t
        ok = r.log10_false_alarm <= LIMIT_LOG10
        passed, total = passed + ok, total + 1
        print(f"| {group} | {model} | {label} | {r.statistic:.2f} | "
              f"{r.log10_false_alarm:.1f} | {r.correlation:.3f} | "
              f"{'present' if ok else '**absent**'} | "
              f"{r.registration.get('method', 'same faces')} | {r.missing_fraction:.3f} | "
              f"{dt:.1f} |", flush=True)
    print(f"\nDetected {passed}/{total}.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
