"""Wall time and accuracy of registration + remeshing on real meshes.

For each mesh: a suspect made by a random similarity (scale in [0.1, 10]) of a 30 %-simplified
copy (pymeshlab quadric edge collapse), then ``register_to`` and ``remesh_onto``; also the
paper's anisotropic attack (×2 in Z, 20° about Y) on the full mesh with shuffled faces.

    . .venv/bin/activate && python benchmarks/bench_registration.py [mesh ...]

Errors are max |registered − true| over the original's vertices, as a fraction of the
bounding-box diagonal.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pymeshlab
from scipy.spatial.transform import Rotation

from meshmark.alignment.registration import register_to
from meshmark.alignment.remesh import remesh_onto

MESHES = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"
DEFAULT = ("cow.obj", "stanford-bunny.obj", "igea.ply")


def load(name: str) -> tuple[np.ndarray, np.ndarray]:
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(MESHES / name))
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)


def simplify(V: np.ndarray, F: np.ndarray, removed: float) -> tuple[np.ndarray, np.ndarray]:
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F))
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=int(len(F) * (1 - removed)))
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)


def timed(fn, *args, **kwargs):
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0


def bench(name: str, seed: int = 0) -> None:
    V, F = load(name)
    ref = np.zeros(len(V), bool)
    ref[F.ravel()] = True
    diag = float(np.linalg.norm(np.ptp(V[ref], axis=0)))
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    s = float(10 ** rng.uniform(-1, 1))
    t = rng.uniform(-5, 5, 3) * diag

    Vs, Fs = simplify(V, F, 0.3)
    Vs = s * Vs @ R.T + t
    reg, t_reg = timed(lambda: register_to(V, F, V_suspect=Vs, F_suspect=Fs))
    err = np.abs(reg.transform(s * V @ R.T + t) - V)[ref].max() / diag
    (V_hat, missing), t_rem = timed(lambda: remesh_onto(V, F, V_suspect=reg.V, F_suspect=Fs))
    moved = np.linalg.norm(V_hat - V, axis=1)[ref & ~missing]
    print(f"{name:20s} m={len(V):7d}  sim+simp30: register {t_reg:5.2f} s (err {err:.1e}, "
          f"rms {reg.rms / diag:.1e}, scale {s:.3g})  remesh {t_rem:5.2f} s "
          f"(missing {missing[ref].mean():.2%}, median move {np.median(moved) / diag:.1e})")

    A = Rotation.from_euler("y", 20, degrees=True).as_matrix() @ np.diag([1.0, 1.0, 2.0])
    Fp = F[rng.permutation(len(F))]
    reg, t_aff = timed(lambda: register_to(V, F, V_suspect=V @ A.T, F_suspect=Fp))
    err = np.abs(reg.V - V)[ref].max() / diag
    print(f"{'':20s} {'':9s}  anisotropic: register {t_aff:5.2f} s (err {err:.1e}, "
          f"affine {'yes' if reg.affine is not None else 'NO'})")


def main(argv: list[str]) -> int:
    for name in argv or DEFAULT:
        bench(name)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
