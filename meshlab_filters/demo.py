"""``meshmark demo``: watermark the cow that pymeshlab ships, attack it, verify, print a table."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import pymeshlab

import meshmark
from meshmark.evaluation.metrics import diffusion_error, laplacian_error

DEMO_ATTACKS: tuple[tuple[str, object], ...] = (
    ("noise", 0.1),
    ("smoothing", 10),
    ("umbrella_smoothing", 5),
    ("quantization", 9),
    ("similarity", None),
    ("anisotropic", None),
    ("reordering", None),
    ("cropping", 10),
    ("simplification", 30),
    ("subdivision", "loop"),
    ("retopology", 1.0),
    ("spectral_compression", 1500),
)


def cow_path() -> Path:
    """The cow (the paper's) that the pymeshlab wheel ships."""
    return Path(pymeshlab.__file__).parent / "tests" / "sample_meshes" / "cow.obj"


def run_demo(out: str | None = None, seed: int = 2009) -> int:
    from meshlab_filters.distance import mrms
    from meshlab_filters.io import load_mesh, save_mesh_like

    folder = Path(out) if out else Path(tempfile.mkdtemp(prefix="meshmark-demo-"))
    folder.mkdir(parents=True, exist_ok=True)
    cow = load_mesh(cow_path())
    V, F = cow.V, cow.F
    print(f"meshmark {meshmark.__version__} demo: {cow_path().name}, {len(V)} vertices, "
          f"{len(F)} faces; files in {folder}")

    t0 = time.perf_counter()
    V_w, key = meshmark.embed(V, F, seed=seed)
    t_embed = time.perf_counter() - t0
    key.save(folder / "cow.key.json", force=True)
    save_mesh_like(cow, V_w, folder / "cow_watermarked.obj", force=True)
    V_other, _ = meshmark.embed(V, F, seed=seed + 1)
    distortion = mrms(V, F, V_w, F)
    print(f"embedded {key.bits} bits (scheme {key.scheme}, {key.n_patches} sub-meshes) in "
          f"{t_embed:.2f} s; MRMS {distortion:.4f} % of the bbox diagonal, "
          f"D {diffusion_error(V, V_w, F):.3e}, G {laplacian_error(V, V_w, F):.3e}")

    rows: list[tuple[str, np.ndarray, np.ndarray, bool]] = [
        ("watermarked", V_w, F, True),
        ("original (never marked)", V, F, False),
        ("other key's watermark", V_other, F, False),
    ]
    try:
        from meshlab_filters.attacks import run_attack
    except ImportError:
        run_attack = None
    if run_attack is not None:
        for name, level in DEMO_ATTACKS:
            Va, Fa = run_attack(name, V_w, F, level=level, seed=seed)
            label = name if level is None else f"{name} {level}"
            rows.append((label, Va, Fa, True))

    header = (f"{'case':<28} {'corr':>7} {'verdict':>8} {'errors':>7} {'P(false alarm)':>14} "
              f"{'D':>10} {'G':>10}")
    print(header)
    print("-" * len(header))
    wrong = 0
    for label, Vs, Fs, expected in rows:
        r = meshmark.verify(V, F, Vs, Fs, key)
        same = Vs.shape == V.shape and np.array_equal(Fs, F)
        d = f"{diffusion_error(V, Vs, F):10.3e}" if same else f"{'-':>10}"
        g = f"{laplacian_error(V, Vs, F):10.3e}" if same else f"{'-':>10}"
        verdict = "present" if r.present else "absent"
        wrong += r.present != expected
        print(f"{label:<28} {r.correlation:7.3f} {verdict:>8} {r.bit_errors:>4}/{r.bits:<2} "
              f"{_probability(r):>14} {d} {g}")
        if r.present != expected:
            print(f"{'':<28} ^ not the expected verdict: {why_unexpected(r, expected, len(V))}")
    print(f"{len(rows) - wrong}/{len(rows)} verdicts as expected "
          "(present for the watermarked copies, absent for the others); "
          "docs/ROBUSTNESS.md has the full table on the shared models")
    return 0


def _probability(r: meshmark.VerifyResult) -> str:
    """The verdict's false-alarm probability; below float range, from its log10."""
    p = r.false_alarm_probability
    return f"{p:.2e}" if p > 0 else f"1e{r.log10_false_alarm:.0f}"


def why_unexpected(r: meshmark.VerifyResult, expected: bool, n_vertices: int) -> str:
    """A sentence on a verdict that is not the expected one (printed under its row)."""
    if expected:
        return (f"the attack destroyed too much of the mark for this {n_vertices:,}-vertex "
                f"model (statistic {r.statistic:.2f}; present needs a false-alarm probability "
                f"≤ {r.max_false_positive:g}); docs/ROBUSTNESS.md lists the known "
                "shortfalls")
    return (f"an unmarked copy read present (probability {_probability(r)}): this should "
            "not happen — please report it")
