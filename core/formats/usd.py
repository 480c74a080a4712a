"""USD (``.usd``, ``.usda``, ``.usdc``, ``.usdz``) read, for verifying a suspect.

Needs Pixar's ``usd-core`` (PyPI; import name ``pxr``): an optional extra,
``pip install 'meshmark[usd]'``. Nothing imports ``pxr`` in this process: the file is read
by :mod:`meshmark.formats.usd_child` in a child process of the same interpreter, because
usd-core parses in C++ and a hostile file can crash it (measured: SIGSEGV on deeply
nested layer metadata) — in a child that is one line and exit 2, and the time is
bounded by ``USD_TIMEOUT_S``. Without usd-core the read is refused with one line,
"reading USD needs usd-core: pip install usd-core".

What is read (the loader table's view, like a glTF suspect's):

* Every ``Mesh`` prim the stage draws: composed (sublayers, references, payloads,
  variants and instancing as authored, instance proxies included), active, visible,
  of purpose ``default`` or ``render`` (``proxy`` and ``guide`` meshes are skipped),
  at the earliest authored time (the default value when there are no time samples).
  Meshes under a ``PointInstancer`` are skipped and point instancing is not expanded.
* Each mesh's ``points`` put in the world frame by its full ``xformOp`` stack
  (``ComputeLocalToWorldTransform``: every ancestor's ops, ``!resetXformStack!``
  respected), all meshes concatenated and coincident vertices welded exactly
  (``meshmark.welding.weld``) — the same rule as a multi-mesh glTF suspect
  (``load_gltf_mesh(weld=True)``): one mesh in the world frame, registered onto the
  original. A suspect is registered anyway, so the pose is only a good start.
* ``faceVertexCounts``/``faceVertexIndices`` polygons fan-triangulated (as OBJ quads
  are); faces listed in ``holeIndices`` dropped; ``orientation = "leftHanded"`` and a
  mirroring transform flip the winding back. The control cage is read: a
  ``subdivisionScheme`` (Catmull-Clark by default in USD) is not applied.
* Stage ``metersPerUnit`` and ``upAxis`` are **not** applied: verification registers the
  suspect onto the original with rotation and scale (pose-invariant), so units and the
  up axis do not change the verdict.
* Composition dependencies are followed only inside the file's folder (or its ``.usdz``);
  see :mod:`meshmark.formats.usd_child`.

Not written: a USD file is refused as an output (``meshmark embed`` a USD original into
OBJ/PLY/OFF), since meshmark cannot keep everything else of a composed stage unchanged.
"""

from __future__ import annotations

import importlib.util
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from ..errors import MeshError
from .common import LoadedMesh, fail, triangulate

__all__ = ["NEEDS_USD_CORE", "USD_EXTENSIONS", "USD_TIMEOUT_S", "child_command", "read",
           "read_usd_meshes", "usd_core_available"]

#: The extensions read through usd-core.
USD_EXTENSIONS = ("usd", "usda", "usdc", "usdz")
#: Longest a read may take (seconds) before the child is killed and the file refused.
USD_TIMEOUT_S = 120.0
#: The one line a missing usd-core gives.
NEEDS_USD_CORE = "reading USD needs usd-core: pip install usd-core"


def usd_core_available() -> bool:
    """Whether usd-core (``pxr``) is installed, without importing it."""
    return importlib.util.find_spec("pxr") is not None


def child_command(path: Path, max_bytes: int) -> list[str]:
    """The command that reads ``path`` (:mod:`meshmark.formats.usd_child`, by file path)."""
    script = Path(__file__).with_name("usd_child.py")
    return [sys.executable, str(script), str(path), str(int(max_bytes))]


def _run_child(path: Path, max_bytes: int) -> bytes:
    """The child's ``.npz`` for ``path``; MeshError (one line) on a refusal, a crash or a
    timeout."""
    try:
        proc = subprocess.run(child_command(path, max_bytes), stdin=subprocess.DEVNULL,
                              capture_output=True, timeout=USD_TIMEOUT_S, check=False)
    except subprocess.TimeoutExpired:
        raise fail(path, f"reading it took longer than {USD_TIMEOUT_S:g} s (stopped)") \
            from None
    except OSError as exc:
        raise fail(path, f"cannot start the USD reader ({exc.strerror or exc})") from None
    if proc.returncode == 0:
        return proc.stdout
    refused = [ln for ln in proc.stderr.decode("utf-8", "replace").splitlines()
               if ln.startswith("REFUSED: ")]
    if refused:
        reason = refused[-1].removeprefix("REFUSED: ")
        if reason == NEEDS_USD_CORE:
            raise fail(path, NEEDS_USD_CORE)
        raise fail(path, reason)
    if proc.returncode < 0:
        raise fail(path, f"the USD library crashed reading it (signal {-proc.returncode}): "
                          "a malformed or hostile file")
    tail = " ".join(proc.stderr.decode("utf-8", "replace").split())[-200:]
    raise fail(path, f"the USD reader failed (exit {proc.returncode}: {tail})")


def read_usd_meshes(path: Path, max_bytes: int) -> tuple[list[dict], dict]:
    """Every drawn Mesh prim of USD file ``path``, unchecked: ``([{"path", "points",
    "counts", "indices", "holes", "matrix" (4×4, column vectors), "left_handed"}],
    manifest)``. Raises MeshError (one line)."""
    if not usd_core_available():
        raise fail(path, NEEDS_USD_CORE)
    reply = _run_child(path, max_bytes)
    try:
        with np.load(io.BytesIO(reply), allow_pickle=False) as npz:
            manifest = json.loads(npz["manifest"].tobytes().decode())
            meshes = []
            for k, info in enumerate(manifest["meshes"]):
                meshes.append({**info, **{name: npz[f"{name}{k}"] for name in (
                    "points", "counts", "indices", "holes", "matrix")}})
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise fail(path, f"the USD reader's reply is unreadable ({exc})") from None
    return meshes, manifest


def _triangles(mesh: dict, path: Path) -> np.ndarray:
    """(t, 3) triangles of one mesh prim: holes dropped, fans, winding made right-handed."""
    name = mesh["path"]
    counts, indices, holes = mesh["counts"], mesh["indices"], mesh["holes"]
    n = len(mesh["points"])
    if int(counts.sum()) != len(indices):
        raise fail(path, f"mesh {name}: faceVertexCounts add up to {int(counts.sum())} but "
                          f"faceVertexIndices has {len(indices)} entries")
    if len(indices) and (indices.min() < 0 or indices.max() >= n):
        bad = int(indices[(indices < 0) | (indices >= n)][0])
        raise fail(path, f"mesh {name}: face vertex index {bad} outside 0..{n - 1}")
    if len(holes) and (holes.min() < 0 or holes.max() >= len(counts)):
        raise fail(path, f"mesh {name}: holeIndices name a face outside 0..{len(counts) - 1}")
    if len(holes):
        keep = np.ones(len(counts), dtype=bool)
        keep[holes] = False
        corner_keep = np.repeat(keep, counts)
        counts, indices = counts[keep], indices[corner_keep]
    try:
        F = triangulate(counts, indices, path)
    except MeshError as exc:  # names the face; add the prim
        raise fail(path, f"mesh {name}: {str(exc).removeprefix(f'cannot read mesh {path}: ')}"
                   ) from None
    M = mesh["matrix"]
    if mesh["left_handed"] != bool(np.linalg.det(M[:3, :3]) < 0):
        F = F[:, [0, 2, 1]]
    return F


def read(raw: bytes, path: Path, *, max_bytes: int | None = None) -> LoadedMesh:
    """The loader table's reader (``meshmark.formats.FORMATS['usd'|'usda'|'usdc'|'usdz']``):
    every drawn mesh in the world frame, concatenated and welded (module docstring).
    ``raw`` is not used (usd-core opens the file itself, and the layers it refers to)."""
    from ..welding import weld
    from .common import MAX_FILE_BYTES

    limit = MAX_FILE_BYTES if max_bytes is None else int(max_bytes)
    meshes, manifest = read_usd_meshes(path, limit)
    Vs, Fs, row = [], [], 0
    for mesh in meshes:
        P, M = mesh["points"], mesh["matrix"]
        if P.ndim != 2 or P.shape[1] != 3 or M.shape != (4, 4):
            raise fail(path, f"mesh {mesh['path']}: points are not 3-vectors")
        if not (np.isfinite(P).all() and np.isfinite(M).all()):
            raise fail(path, f"mesh {mesh['path']}: NaN or infinite points or transform")
        F = _triangles(mesh, path)
        if not len(F):
            continue
        Vs.append(P @ M[:3, :3].T + M[:3, 3])
        Fs.append(F + row)
        row += len(P)
    if not Vs:
        skipped = ", ".join(f"{n} {why}" for why, n in manifest.get("skipped", {}).items())
        raise fail(path, "the stage draws no mesh with faces"
                         + (f" (skipped: {skipped})" if skipped else ""))
    V, F, _ = weld(np.vstack(Vs), np.vstack(Fs))
    return LoadedMesh(V, F, path, path.suffix.lower().lstrip("."), np.dtype(np.float32),
                      int(len(F)), None, None)
