"""Mesh files: exact vertex records in, patched files out — one module per format behind a
loader table (``FORMATS``), shared by every front end.

Reading
-------
``load_mesh(path)`` returns a :class:`LoadedMesh` whose ``V`` rows are the file's vertex
records, in file order, all of them (unreferenced vertices kept, no splitting at UV or
normal seams), and whose ``F`` holds the faces, polygons fan-triangulated.

* glTF 2.0 (``.gltf``, ``.glb``; ``gltf``, pygltflib's document model): the whole default
  scene, node transforms applied, seam copies welded — the view a suspect is verified
  in. A glTF is marked and written back mesh by mesh by its own use case
  (``meshmark.usecases_gltf``), which keeps everything but the positions.
* USD (``.usd``, ``.usda``, ``.usdc``, ``.usdz``; ``usd``, through the optional usd-core in a
  child process): read only — every drawn Mesh prim in the world frame, welded, the
  same view as a glTF suspect. Never written (``check_writable``).
* OBJ, OFF (ASCII) and PLY (ASCII, binary little/big endian, ``face`` and ``tristrips``
  elements) are parsed here with numpy (``obj``, ``off``, ``ply``). pymeshlab 2025.7 reads
  the 20 shared meshes with the right counts and exact float64 values, but it was
  measured to fail silently on bad input, which meshmark must report: an OBJ vertex
  ``v nan 0 0`` is dropped (the vertex count shrinks and every later index shifts), a
  face with an out-of-range index is dropped, and an OBJ cut in half loads as a partial
  mesh. Our own parser also knows where every vertex record sits in the file, which
  ``save_mesh_like`` needs.
* Formats the table lacks (STL, 3DS, COLLADA, ...) and variants a reader leaves aside
  (binary OFF) go to the caller's ``fallback`` — pymeshlab on the MeshLab side
  (``meshlab_filters.io``); without one they are refused with one line. **STL** stores
  independent triangles; pymeshlab's importer unifies corners with identical
  coordinates, giving the vertices in the order of their first appearance.
* Truncation: PLY and OFF declare their element counts, so a short file is always caught.
  OBJ has no counts; a cut is caught when it leaves a partial last face, face indices
  beyond the vertices read, or disagrees with a "# Vertices: N" / "# Faces: M" header
  comment (MeshLab writes these); a cut exactly at a line end of a comment-less OBJ's
  face block cannot be told from a smaller mesh.
* Not supported in OBJ: line continuations (a trailing backslash) inside ``v``/``f``
  records. ``l``, ``p``, ``vt``, ``vn`` records are ignored for the computation (and kept
  on writing).
* ASCII PLY coordinates are written as float64 digits even when the header says
  ``float``; meshmark reads them back exactly, other tools may round them to float32.

Writing
-------
``save_mesh_like`` patches only the coordinate tokens (text) or x/y/z fields (binary PLY)
of the original file, so polygons, UVs, normals, colours, groups and comments survive
byte for byte. Text coordinates are written with ``repr`` (shortest string that
round-trips the float64 exactly). Binary PLY keeps the stored dtype: a float32 file
(igea.ply) stays float32, so the written positions are V_new rounded to float32
(relative error <= 6e-8) - a watermark must be strong enough to survive that rounding.

``save_mesh`` writes OBJ, OFF and PLY itself (exact float64, nothing but vertices and
triangles) and every other format through the fallback.

Every write goes through ``meshmark.files`` (temporary file in the target folder, fsync,
rename; never over an existing file unless ``force``). ``mesh_writer`` and
``mesh_writer_like`` return the writer itself, for commands that write several files
all or nothing (``meshmark.files.FileSet``).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from ..errors import MeshError
from ..files import FileSet, Writer
from . import gltf, obj, off, ply, usd
from .common import (
    MAX_FILE_BYTES,
    BinaryPlyLayout,
    LoadedMesh,
    TextLayout,
    Unsupported,
    check_arrays,
    check_mesh,
    ext_of,
    fail,
    patch_text,
    read_regular_file,
    regular_file_size,
)

__all__ = [
    "FORMATS",
    "MAX_FILE_BYTES",
    "Fallback",
    "LoadedMesh",
    "NATIVE_FORMATS",
    "READ_ONLY_FORMATS",
    "SCENE_FORMATS",
    "check_writable",
    "is_scene",
    "load_mesh",
    "mesh_writer",
    "mesh_writer_like",
    "save_mesh",
    "save_mesh_like",
]


@dataclass(frozen=True)
class Format:
    """One entry of the loader table: parse a file's bytes, serialise (V, F).

    scene: the file is a scene of several meshes whose positions are patched in place
    (glTF): ``read`` gives the whole scene as one welded mesh (to verify a suspect),
    ``to_bytes`` is None (a scene cannot be rebuilt from arrays), and marking or
    verifying the file itself goes through its own use case
    (``meshmark.usecases_gltf.embed_gltf`` / ``verify_gltf``), which front ends pick by
    this flag.

    ``to_bytes`` None without ``scene`` (USD): read only — the whole stage as one welded
    world-frame mesh, like a glTF suspect; never written (:func:`check_writable`).
    """

    read: Callable[[bytes, Path], LoadedMesh]
    to_bytes: Callable[[np.ndarray, np.ndarray], bytes] | None
    scene: bool = False


#: The formats meshmark reads (and, but for the scenes, writes) itself (lower-case
#: extension, no dot).
FORMATS: dict[str, Format] = {
    "obj": Format(obj.read, obj.to_bytes),
    "off": Format(off.read, off.to_bytes),
    "ply": Format(ply.read, ply.to_bytes),
    "glb": Format(gltf.read_for_table, None, scene=True),
    "gltf": Format(gltf.read_for_table, None, scene=True),
    # USD: read only (to verify a suspect, or as an original marked into another format)
    **{ext: Format(usd.read, None) for ext in usd.USD_EXTENSIONS},
}
NATIVE_FORMATS = tuple(FORMATS)
SCENE_FORMATS = tuple(ext for ext, fmt in FORMATS.items() if fmt.scene)
#: Formats read but never written (``Format.to_bytes`` None and not a scene).
READ_ONLY_FORMATS = tuple(ext for ext, fmt in FORMATS.items()
                          if fmt.to_bytes is None and not fmt.scene)


def is_scene(path: str | os.PathLike) -> bool:
    """True for a file of a scene format (``.gltf``/``.glb``): see ``Format.scene``."""
    fmt = FORMATS.get(ext_of(Path(path)))
    return fmt is not None and fmt.scene


class Fallback(Protocol):
    """Reads and writes what the table lacks (``meshlab_filters.io.PYMESHLAB``)."""

    def read(self, path: Path, ext: str) -> LoadedMesh: ...

    def write(self, V: np.ndarray, F: np.ndarray, path: Path) -> None: ...


def _no_fallback(path: Path, ext: str, verb: str) -> MeshError:
    return MeshError(f"cannot {verb} {path}: unknown mesh format '.{ext}' (meshmark itself "
                     f"handles {', '.join(NATIVE_FORMATS).upper()}; other formats need the "
                     "MeshLab side, meshlab_filters.io)")


def load_mesh(path: str | os.PathLike, *, fallback: Fallback | None = None,
              max_bytes: int | None = None) -> LoadedMesh:
    """Read a triangle/polygon mesh file.

    Args:
        path: OBJ, OFF, PLY, or a format ``fallback`` reads.
        fallback: reader/writer for the other formats (None: refuse them).
        max_bytes: largest file accepted (default ``MAX_FILE_BYTES``, 4 GiB); a file is
            untrusted input, and its size bounds what reading it may cost.

    Returns:
        LoadedMesh with V (m, 3) float64 = the file's vertex records in order (unreferenced
        ones included) and F (t, 3) int64 triangles.

    Raises:
        MeshError: one line naming the file: missing, a directory, a FIFO, socket or
            device (never opened), larger than ``max_bytes``, empty, unreadable or
            truncated, element counts the file size cannot hold, unknown extension,
            non-finite or too large coordinates, no faces, or face indices out of range.
    """
    p = Path(path)
    limit = MAX_FILE_BYTES if max_bytes is None else int(max_bytes)
    size = regular_file_size(p, limit, fail)
    ext = ext_of(p)
    if not ext:
        raise fail(p, "no file extension, so the format is unknown")
    if size == 0:
        raise fail(p, "file is empty")
    fmt = FORMATS.get(ext)
    mesh = None
    if fmt is not None:
        raw = read_regular_file(p, limit, fail)
        try:
            mesh = fmt.read(raw, p)
        except Unsupported:
            mesh = None
    if mesh is None:
        if fallback is None:
            raise _no_fallback(p, ext, "read")
        mesh = fallback.read(p, ext)
    check_mesh(mesh.V, mesh.F, p)
    return mesh


def check_writable(out_path: str | os.PathLike) -> None:
    """Raise MeshError now when meshmark never writes ``out_path``'s format (USD), so a
    command can refuse before the work. Other formats are checked by the writers."""
    p = Path(out_path)
    ext = ext_of(p)
    if ext in READ_ONLY_FORMATS:
        raise MeshError(f"cannot write {p}: meshmark reads .{ext} files (to verify them, or "
                        "to mark them into another format) but does not write them; write "
                        "OBJ, PLY or OFF instead")


def mesh_writer(V: np.ndarray, F: np.ndarray, out_path: str | os.PathLike, *,
                fallback: Fallback | None = None) -> Writer:
    """The writer of a triangle mesh file; the format is ``out_path``'s extension.

    V (m, 3) float and F (t, 3) int are checked now (MeshError), so a bad mesh fails
    before anything is written. The writer writes exact float64 (``repr`` in OBJ/OFF,
    binary float64 in PLY); formats outside the table go to ``fallback``.
    """
    p = Path(out_path)
    V, F = check_arrays(V, F, p)
    ext = ext_of(p)
    if not ext:
        raise MeshError(f"cannot write {p}: no file extension, so the format is unknown")
    fmt = FORMATS.get(ext)
    if fmt is not None and fmt.scene:
        raise MeshError(f"cannot write {p} from a mesh: a .{ext} file is written only as a "
                        f"marked copy of a .{ext} input (meshmark embed IN.{ext} OUT.{ext})")
    check_writable(p)
    if fmt is not None and fmt.to_bytes is not None:
        data = fmt.to_bytes(V, F)
        return lambda tmp: tmp.write_bytes(data)
    if fallback is None:
        raise _no_fallback(p, ext, "write")
    return lambda tmp: fallback.write(V, F, tmp)


def mesh_writer_like(loaded: LoadedMesh, V_new: np.ndarray, out_path: str | os.PathLike, *,
                     fallback: Fallback | None = None) -> Writer:
    """The writer of ``loaded`` with only its vertex positions replaced by ``V_new``.

    Same format as the input (``out_path`` has the input's extension): the original bytes
    are patched, so faces (quads stay quads), texture coordinates, normals, colours,
    groups, comments and vertex order survive; text coordinates are written with
    ``repr`` (exact float64 round trip), binary PLY keeps its field dtype (float32 files
    round V_new to float32). Formats read through the fallback (STL, ...) and a different
    output extension are written as by :func:`mesh_writer` from ``(V_new, loaded.F)``
    (triangles only, other attributes dropped).

    Raises MeshError now for a wrong shape or non-finite V_new (m, 3).
    """
    p = Path(out_path)
    V_new = np.asarray(V_new, dtype=np.float64)
    if V_new.shape != loaded.V.shape:
        raise MeshError(f"cannot write {p}: {V_new.shape[0] if V_new.ndim else 0} new "
                        f"positions given for a mesh of {loaded.V.shape[0]} vertices "
                        f"(shape {V_new.shape}, expected {loaded.V.shape})")
    if not np.isfinite(V_new).all():
        raise MeshError(f"cannot write {p}: vertex coordinates contain NaN or inf")
    if ext_of(p) != loaded.ext or not loaded.patchable:
        return mesh_writer(V_new, loaded.F, p, fallback=fallback)
    assert loaded.raw is not None
    if isinstance(loaded.layout, TextLayout):
        data = patch_text(loaded.raw, loaded.layout, V_new, p)
    else:
        assert isinstance(loaded.layout, BinaryPlyLayout)
        data = ply.patch_binary(loaded.raw, loaded.layout, V_new, p)
    return lambda tmp: tmp.write_bytes(data)


def save_mesh(V: np.ndarray, F: np.ndarray, out_path: str | os.PathLike, *,
              force: bool = False, fallback: Fallback | None = None) -> Path:
    """Write a triangle mesh atomically (see :func:`mesh_writer`); its folder must exist.

    Raises MeshError (bad arrays, unknown format) or FileError (missing folder, existing
    target without ``force``). Nothing is written then.
    """
    writer = mesh_writer(V, F, out_path, fallback=fallback)
    with FileSet(force=force) as files:
        p = files.add(out_path, writer)
        files.commit()
    return p


def save_mesh_like(loaded: LoadedMesh, V_new: np.ndarray, out_path: str | os.PathLike, *,
                   force: bool = False, fallback: Fallback | None = None) -> Path:
    """Write ``loaded`` with new positions atomically (see :func:`mesh_writer_like`).

    Never over an existing file — the input file included — unless ``force``.
    """
    writer = mesh_writer_like(loaded, V_new, out_path, fallback=fallback)
    with FileSet(force=force, protect=[loaded.path]) as files:
        p = files.add(out_path, writer)
        files.commit()
    return p
