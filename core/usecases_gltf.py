"""The glTF use cases: mark a ``.gltf``/``.glb`` mesh by mesh, verify it, measure it.

The embed use case of ``meshmark.usecases`` marks one mesh array and writes it through a
writer; a glTF file is a scene of several meshes whose positions are patched in place,
so it has its own: ``embed_gltf`` marks every glTF mesh (all its primitives together,
seam copies welded with ``meshmark.welding``) in its local frame, then writes the marked
file and one key per mesh as ONE ``meshmark.files.FileSet`` — all or nothing.
``verify_gltf`` checks every mesh that has a key; ``check_gltf`` gives the same with the
arrays that were verified (for the report). ``gltf_displacement`` compares a file with
its marked copy (distortion, preview).

Multi-mesh key policy (docs/FORMATS.md): one glTF mesh → the key file given; several →
one key per mesh, ``<key stem>.<mesh label><key suffix>`` (``gltf_key_paths``).
"""

from __future__ import annotations

import os
import re
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import FileError, KeyFormatError, MeshError, PayloadError
from .files import FileSet
from .formats.gltf import GltfScene, load_gltf_mesh, read_gltf
from .formats.gltf_container import PrimId
from .formats.gltf_write import add_gltf_like
from .key import Key
from .verification import VerifyResult, verify
from .welding import embed_welded, weld, welded_pair, welded_suspect

__all__ = ["GltfCheck", "check_gltf", "embed_gltf", "gltf_displacement", "gltf_key_paths",
           "mesh_labels", "verify_gltf"]


def _label(name: str | None, index: int, used: set[str]) -> str:
    base = re.sub(r"[^A-Za-z0-9_-]+", "_", name).strip("_")[:48] if name else ""
    label = base or f"mesh{index}"
    if label in used:
        label = f"{label}-{index}"
    used.add(label)
    return label


def mesh_labels(scene: GltfScene) -> dict[int, str]:
    """{mesh index: label}: the mesh's name reduced to [A-Za-z0-9_-] (at most 48
    characters), ``mesh<i>`` when unnamed, ``-<i>`` appended when two labels collide."""
    used: set[str] = set()
    return {mi: _label(scene.mesh_name(mi), mi, used) for mi in range(scene.mesh_count())}


def gltf_key_paths(scene: GltfScene, key_path: str | os.PathLike) -> dict[int, Path]:
    """{mesh index: key file} under the multi-mesh key policy (docs/FORMATS.md).

    A file with one glTF mesh uses ``key_path`` itself; a file with several uses one key
    per mesh, ``<key stem>.<mesh label><key suffix>`` beside it (``mesh_labels``).
    """
    kp = Path(key_path)
    if scene.mesh_count() == 1:
        return {0: kp}
    return {mi: kp.with_name(f"{kp.stem}.{label}{kp.suffix or '.json'}")
            for mi, label in mesh_labels(scene).items()}


def embed_gltf(path_in: str | os.PathLike, path_out: str | os.PathLike,
               key_path: str | os.PathLike, *, force: bool = False, weld_tol: float = 0.0,
               **embed_kwargs: Any) -> dict[str, Any]:
    """Mark a glTF file mesh by mesh; write the marked file and one key per mesh.

    Each glTF mesh (all its primitives together, seam copies welded with
    ``meshmark.welding``) is marked with ``meshmark.embed`` in its local frame, so every
    node instancing it carries the mark. Keys follow ``gltf_key_paths``; each records
    ``extra['gltf'] = {mesh, name, vertices}`` and ``extra['welded']``. Meshes too small
    for the payload are left unmarked and listed under ``skipped``; if no mesh can be
    marked, nothing is written and ``PayloadError`` is raised.
    seed: one seed for every mesh if given; else a fresh random one per mesh.
    force: replace existing targets (never the input's own side files).

    Every target is checked before the eigen-solves (FileError); the marked file (with
    its side files) and the keys are written as one FileSet, so a failure leaves none.

    Returns {"output": path, "meshes": [{mesh, name, key, vertices, welded_vertices}],
    "skipped": [{mesh, name, reason}]}.
    """
    scene = read_gltf(path_in)
    keys = gltf_key_paths(scene, key_path)
    out = Path(path_out)
    files = FileSet(force=force, protect=[scene.path])
    targets = [out, *keys.values()]
    for target in targets:  # before any computation
        files.check(target)
    if len({os.path.abspath(p) for p in targets}) < len(targets):
        raise FileError("the output file and the key must be different files")
    owner: dict[int, int] = {}
    for p in scene.primitives:
        if owner.setdefault(p.position_accessor, p.id[0]) != p.id[0]:
            raise MeshError(f"{scene.path}: POSITION accessor {p.position_accessor} is shared "
                            "by two meshes; marking them separately is not supported")
    new_positions: dict[PrimId, np.ndarray] = {}
    marked: list[dict[str, Any]] = []
    skipped: list[dict[str, Any]] = []
    staged_keys: list[tuple[Path, Key]] = []
    for mi in range(scene.mesh_count()):
        V, F, accessors, offsets = scene.mesh_group(mi)
        name = scene.mesh_name(mi)
        if not len(F):
            skipped.append({"mesh": mi, "name": name, "reason": "no triangles"})
            continue
        kw = dict(embed_kwargs)
        if kw.get("seed") is None:
            kw["seed"] = secrets.randbelow(2 ** 31)
        try:
            V_w, key = embed_welded(V, F, tol=weld_tol, **kw)
        except (PayloadError, MeshError) as exc:
            skipped.append({"mesh": mi, "name": name, "reason": str(exc)})
            continue
        key.extra = {**key.extra, "gltf": {"mesh": mi, "name": name, "vertices": int(len(V))}}
        for p in scene.primitives:
            if p.id[0] == mi:
                j = accessors.index(p.position_accessor)
                new_positions[p.id] = V_w[offsets[j]:offsets[j] + len(p.V)]
        staged_keys.append((keys[mi], key))
        marked.append({"mesh": mi, "name": name, "key": str(keys[mi]), "vertices": len(V),
                       "welded_vertices": key.extra["welded"]["welded_vertices"]})
    if not marked:
        raise PayloadError(f"{scene.path}: no mesh could be marked ("
                           + "; ".join(f"mesh {s['mesh']}: {s['reason']}" for s in skipped)
                           + ")")
    with files:
        add_gltf_like(files, scene, new_positions, out)
        for path, key in staged_keys:
            files.add_bytes(path, key.to_json())
        files.commit()
    return {"output": str(out), "meshes": marked, "skipped": skipped}


@dataclass
class GltfCheck:
    """One mesh of a glTF original checked in a suspect: the arrays actually verified
    (welded; (n, 3)/(u, 3) original, (p, 3)/(q, 3) suspect), the key and the result."""

    mesh: int
    label: str
    key_path: Path
    key: Key
    V_original: np.ndarray
    F_original: np.ndarray
    V_suspect: np.ndarray
    F_suspect: np.ndarray
    result: VerifyResult


def check_gltf(original: str | os.PathLike, suspect: str | os.PathLike | tuple,
               key_path: str | os.PathLike, **verify_kwargs: Any) -> list[GltfCheck]:
    """Verify every marked mesh of a glTF original in a suspect (see ``verify_gltf``),
    keeping the welded arrays each verification ran on."""
    scene = read_gltf(original)
    labels = mesh_labels(scene)
    candidates = gltf_key_paths(scene, key_path)
    keys = {mi: p for mi, p in candidates.items() if p.exists()}
    if not keys:
        raise KeyFormatError(f"no key file found for {scene.path} (looked for "
                             + ", ".join(str(p) for p in candidates.values())[:300] + ")")
    sus_scene: GltfScene | None = None
    whole: tuple[np.ndarray, np.ndarray] | None = None
    if isinstance(suspect, tuple):
        whole = (np.asarray(suspect[0], dtype=np.float64), np.asarray(suspect[1]))
    else:
        sus_scene = read_gltf(suspect)
    checks: list[GltfCheck] = []
    for mi, kp in keys.items():
        key = Key.load(kp)
        V0, F0, _, _ = scene.mesh_group(mi)
        Vs = Fs = None
        if sus_scene is not None and mi < sus_scene.mesh_count():
            Vm, Fm, _, _ = sus_scene.mesh_group(mi)
            if Vm.shape == V0.shape and np.array_equal(Fm, F0):
                Vs, Fs = Vm, Fm  # a copy of the same file: compared in its local frame
        if Vs is None:
            if whole is None:
                whole = load_gltf_mesh(sus_scene.path, weld=True)
            Vs, Fs = whole
        V0w, F0w, Vsw, Fsw = welded_pair(V0, F0, Vs, Fs, key)
        result = verify(V0w, F0w, Vsw, Fsw, key, **verify_kwargs)
        checks.append(GltfCheck(mi, labels[mi], kp, key, V0w, F0w, Vsw, Fsw, result))
    return checks


def verify_gltf(original: str | os.PathLike, suspect: str | os.PathLike | tuple,
                key_path: str | os.PathLike, **verify_kwargs: Any) -> dict[str, VerifyResult]:
    """Verify every marked mesh of a glTF original in a suspect.

    original: the unmarked .gltf/.glb. key_path: as given to ``embed_gltf`` (the per-mesh
    keys are found with ``gltf_key_paths``; meshes without a key file are not checked).
    suspect: a .gltf/.glb path or a ``(V, F)`` pair (any other format, loaded by the
    caller). For a glTF suspect whose mesh of the same index has the original's vertex
    count and triangles (a marked or attacked copy of the same file), that mesh is
    compared in its local frame; otherwise the whole suspect scene (world frame, welded)
    is registered onto each original mesh.

    Returns {mesh label (``mesh_labels``): VerifyResult}.
    """
    return {c.label: c.result for c in check_gltf(original, suspect, key_path,
                                                   **verify_kwargs)}


def gltf_displacement(path_in: str | os.PathLike, path_out: str | os.PathLike
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The whole scene of a glTF file and of its marked copy, to measure the mark.

    Both are read in the world frame (``load_gltf_mesh``) and welded with the original's
    map (a marked copy has the same vertices and faces; copies of a seam vertex moved
    alike). Returns ``(V (n, 3) original, V_w (n, 3) marked, F (u, 3))`` in file units.
    """
    V, F = load_gltf_mesh(path_in)
    V2, F2 = load_gltf_mesh(path_out)
    if V2.shape != V.shape or not np.array_equal(F2, F):
        raise MeshError(f"{path_out} does not have the vertices and faces of {path_in}")
    Vw, Fw, rep = weld(V, F)
    V2w, _ = welded_suspect(V2, F2, F, rep, len(Vw))
    return Vw, V2w, Fw
