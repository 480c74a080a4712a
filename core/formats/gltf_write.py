"""glTF 2.0 written back with new positions: every other byte and value kept.

``write_gltf_like`` rewrites only the bytes of the POSITION accessors that get new
positions, and those accessors' ``min``/``max`` (glTF requires them). The JSON is
re-serialised from the parsed document with only those two fields changed, so every
other field — materials, UVs, normals, textures, node transforms, other meshes,
animations, ``extensions``/``extras``, unknown keys — is value-equal, and every buffer
byte outside the rewritten positions is byte-equal (the GLB binary chunk keeps its
length and layout; a GLB's unknown chunks are kept). Output container = input container
(.glb → .glb, .gltf → .gltf); see ``docs/FORMATS.md`` for the .gltf side files.

The files go through ``meshmark.files.FileSet`` (the one atomic writer): side files
first, the main file last, all or nothing. ``add_gltf_like`` adds them to a caller's set,
so that ``meshmark.usecases_gltf.embed_gltf`` writes the marked file and its keys as one
group.
"""

from __future__ import annotations

import base64
import json
import os
import urllib.parse
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import MeshError
from ..files import FileSet
from .gltf import GltfScene
from .gltf_container import (
    COMPONENT,
    DATA_URI,
    PrimId,
    check_file,
    decoded,
    encode,
    glb_bytes,
    json_number,
    side_path,
)

__all__ = ["add_gltf_like", "write_gltf_like"]


def write_gltf_like(scene: GltfScene, new_positions: dict[PrimId, np.ndarray],
                    out_path: str | os.PathLike, *, force: bool = False) -> Path:
    """Write ``scene`` to ``out_path`` with new positions for some primitives.

    Args:
        scene: from ``read_gltf``.
        new_positions: {(mesh, primitive): (m, 3) float64 local-frame positions}; m must
            be the primitive's vertex count. Primitives sharing a POSITION accessor must
            get equal positions (give one of them).
        out_path: .glb for a GLB input, .gltf for a .gltf input. Rewritten external
            buffers of a .gltf go to ``<out stem>.bin`` (``<out stem>.<buffer>.bin`` when
            several are rewritten); other side files are referenced as they are, and
            copied next to the output when it is in another folder.
        force: overwrite existing files.

    Only the POSITION bytes of the given primitives and those accessors' min/max change.
    Raises MeshError (bad positions, wrong container) or FileError (a target that cannot
    or must not be written); nothing is left behind then.
    """
    with FileSet(force=force, protect=[scene.path]) as files:
        out = add_gltf_like(files, scene, new_positions, out_path)
        files.commit()
    return out


def add_gltf_like(files: FileSet, scene: GltfScene, new_positions: dict[PrimId, np.ndarray],
                  out_path: str | os.PathLike) -> Path:
    """Add the files of ``write_gltf_like`` to ``files`` (side files first, the main file
    last); they exist once the caller commits the set. Returns the main file's path."""
    out = Path(out_path)
    want = ".glb" if scene.kind == "glb" else ".gltf"
    if out.suffix.lower() != want:
        raise MeshError(f"cannot write {out}: a {scene.kind.upper()} input is written as "
                        f"{want} (converting between .gltf and .glb is not supported)")
    files.check(out)  # missing folder, a directory, an existing file without force
    doc = json.loads(json.dumps(scene.doc))  # deep copy, plain JSON values
    # -- group by accessor and check -------------------------------------------------
    per_accessor: dict[int, np.ndarray] = {}
    for pid, V_new in new_positions.items():
        prim = scene.primitive(pid)
        V_new = np.asarray(V_new, dtype=np.float64)
        if V_new.shape != prim.V.shape:
            raise MeshError(f"new positions of primitive {tuple(pid)} have shape "
                            f"{V_new.shape}, the file's have {prim.V.shape}")
        if not np.all(np.isfinite(V_new)):
            raise MeshError(f"new positions of primitive {tuple(pid)} are not finite")
        a = prim.position_accessor
        if a in per_accessor and not np.array_equal(per_accessor[a], V_new):
            raise MeshError(f"primitives sharing POSITION accessor {a} were given different "
                            "positions")
        per_accessor[a] = V_new
    # -- patch buffers ---------------------------------------------------------------
    patched: dict[int, bytearray] = {}
    for a, V_new in per_accessor.items():
        acc = doc["accessors"][a]
        where = f"{out}: POSITION accessor {a}"
        if acc.get("sparse"):
            raise MeshError(f"{where} is sparse; writing sparse positions is not supported")
        if acc.get("bufferView") is None:
            raise MeshError(f"{where} has no bufferView to write into")
        buf, off, _, stride = scene.view_span(acc["bufferView"])
        dt = COMPONENT[acc["componentType"]]
        stride = stride or dt.itemsize * 3
        if buf not in patched:
            patched[buf] = bytearray(scene.buffer_bytes(buf))
        stored = encode(V_new, acc, where)
        view = np.ndarray((len(V_new), 3), dtype=dt, buffer=patched[buf],
                          offset=off + int(acc.get("byteOffset", 0)),
                          strides=(stride, dt.itemsize))
        view[...] = stored
        vals = decoded(stored, acc)
        acc["min"] = [json_number(x) for x in vals.min(axis=0)]
        acc["max"] = [json_number(x) for x in vals.max(axis=0)]
    # -- stage files -----------------------------------------------------------------
    staged: list[tuple[Path, bytes]] = []
    if scene.kind == "glb":
        bin_chunk = scene.glb_bin
        for buf, data in patched.items():
            uri = doc["buffers"][buf].get("uri")
            if uri is None:
                bin_chunk = bytes(data)
            else:
                staged.extend(_restage_uri_buffer(scene, doc, buf, data, out, len(patched)))
        staged.append((out, glb_bytes(doc, bin_chunk, scene.glb_other_chunks)))
    else:
        for buf, data in patched.items():
            staged.extend(_restage_uri_buffer(scene, doc, buf, data, out, len(patched)))
        staged.extend(_copied_side_files(scene, doc, out, files.force, set(patched)))
        staged.append((out, (json.dumps(doc, indent=2, ensure_ascii=False) + "\n")
                       .encode("utf-8")))
    _refuse_inputs(staged[:-1], scene)
    for target, data in staged:
        # a copied side file keeps its sub-folder (e.g. textures/), created if missing
        files.add_bytes(target, data, make_folders=target != out)
    return out


def _restage_uri_buffer(scene: GltfScene, doc: dict[str, Any], buf: int, data: bytearray,
                        out: Path, n_patched: int) -> list[tuple[Path, bytes]]:
    """A rewritten buffer stored in a data URI (re-encoded) or a side file (renamed)."""
    uri = doc["buffers"][buf]["uri"]
    if uri.startswith("data:"):
        prefix = uri[:DATA_URI.match(uri).end()]
        doc["buffers"][buf]["uri"] = prefix + base64.b64encode(bytes(data)).decode("ascii")
        return []
    name = f"{out.stem}.bin" if n_patched == 1 else f"{out.stem}.{buf}.bin"
    doc["buffers"][buf]["uri"] = urllib.parse.quote(name)
    return [(out.parent / name, bytes(data))]


def _copied_side_files(scene: GltfScene, doc: dict[str, Any], out: Path, force: bool,
                       rewritten: set[int]) -> list[tuple[Path, bytes]]:
    """Untouched side files (buffers, images) the output still references.

    Same folder: nothing to do. Another folder: copied with their relative path (an
    existing identical file is left alone; a different one needs ``force``).
    """
    src, dst = scene.folder.resolve(), out.parent.resolve()
    if src == dst:
        return []
    staged: list[tuple[Path, bytes]] = []
    for kind in ("buffers", "images"):
        for i, item in enumerate(doc.get(kind) or []):
            uri = item.get("uri") if isinstance(item, dict) else None
            if not isinstance(uri, str) or uri.startswith("data:") or (
                    kind == "buffers" and i in rewritten):
                continue
            source = side_path(scene.folder, uri, scene.path)
            target = side_path(out.parent, uri, out)
            if not source.is_file():
                raise MeshError(f"cannot write {out}: side file {uri!r} of the input is "
                                "missing, so it cannot be copied")
            check_file(source)
            data = source.read_bytes()
            if target.exists():
                if target.read_bytes() == data:
                    continue
                if not force:
                    raise MeshError(f"{target} exists with other content; use --force")
            staged.append((target, data))
    return staged


def _refuse_inputs(side_files: list[tuple[Path, bytes]], scene: GltfScene) -> None:
    """A side file written must never be one the input reads, even with force (the
    output's buffer would replace the input's own)."""
    inputs = {scene.path.resolve()}
    for item in scene.doc.get("buffers") or []:
        uri = item.get("uri") if isinstance(item, dict) else None
        if isinstance(uri, str) and not uri.startswith("data:"):
            inputs.add(side_path(scene.folder, uri, scene.path))
    for target, _ in side_files:
        if target.resolve() in inputs:
            raise MeshError(f"cannot write {target}: it is one of the input's files; choose "
                            "another output name")
