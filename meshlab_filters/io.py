"""Mesh files on the MeshLab side: ``meshmark.formats`` with pymeshlab as its fallback.

OBJ, OFF and PLY are read and written by the core's own readers (``meshmark.formats``,
the same code the Blender extension uses); every other format pymeshlab reads or writes
(STL, 3DS, COLLADA, VRML, binary OFF, ...) goes through ``pymeshlab.MeshSet``. See
``meshmark.formats`` for what is read exactly and how outputs are patched.

* pymeshlab hangs (busy loop) when given a directory, so ``load_mesh`` checks paths
  before it is called.
* **STL** stores independent triangles (three corners per facet, no shared vertices);
  pymeshlab's STL importer unifies corners with identical coordinates
  (``unify_vertices=True``), giving the vertices in the order of their first appearance
  in the facet list. That order is stable under ``save_mesh_like`` -> ``load_mesh`` as
  long as no two distinct vertices share one float32 position. STL stores float32.
* **Quads**: pymeshlab triangulates polygons on load. ``save_mesh_like`` keeps them,
  since it patches the original file; ``filters.arrays_to_mesh`` cannot.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from meshmark import formats
from meshmark.errors import MeshError
from meshmark.files import atomic_write
from meshmark.formats import NATIVE_FORMATS, LoadedMesh
from meshmark.formats.common import ext_of, fail

__all__ = [
    "LoadedMesh",
    "NATIVE_FORMATS",
    "PYMESHLAB",
    "atomic_write",
    "load_mesh",
    "save_mesh",
    "save_mesh_like",
]


class _Pymeshlab:
    """``meshmark.formats.Fallback`` through pymeshlab (imported only when used)."""

    def read(self, path: Path, ext: str) -> LoadedMesh:
        import pymeshlab

        ms = pymeshlab.MeshSet()
        try:
            ms.load_new_mesh(str(path))
        except pymeshlab.PyMeshLabException as exc:
            msg = " ".join(str(exc).split())
            if "Unknown format" in msg:
                raise fail(path, f"unknown mesh format '.{ext}'") from None
            raise fail(path, f"pymeshlab could not read it ({msg})") from None
        mesh = ms.current_mesh()
        if not mesh.is_compact():
            mesh.compact()
        V = np.asarray(mesh.vertex_matrix(), dtype=np.float64)
        F = np.asarray(mesh.face_matrix(), dtype=np.int64).reshape(-1, 3)
        coord = np.dtype(np.float32) if ext == "stl" else np.dtype(np.float64)
        return LoadedMesh(V, F, path, ext, coord, F.shape[0], None, None)

    def write(self, V: np.ndarray, F: np.ndarray, path: Path) -> None:
        import pymeshlab

        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
        ext = ext_of(path)
        kwargs = {"save_face_color": False} if ext == "stl" else {}
        try:
            ms.save_current_mesh(str(path), **kwargs)
        except pymeshlab.PyMeshLabException as exc:
            msg = " ".join(str(exc).split())
            if "Unknown format" in msg:
                raise MeshError(f"cannot write a .{ext} file: unknown mesh format "
                                f"'.{ext}'") from None
            raise MeshError(f"cannot write a .{ext} file: pymeshlab failed ({msg})") from None


#: The fallback every MeshLab-side reader and writer passes to ``meshmark.formats``.
PYMESHLAB = _Pymeshlab()


def load_mesh(path: str | os.PathLike) -> LoadedMesh:
    """``meshmark.formats.load_mesh`` with pymeshlab for the other formats."""
    return formats.load_mesh(path, fallback=PYMESHLAB)


def save_mesh(V: np.ndarray, F: np.ndarray, out_path: str | os.PathLike, *,
              force: bool = False) -> Path:
    """``meshmark.formats.save_mesh`` with pymeshlab for the other formats."""
    return formats.save_mesh(V, F, out_path, force=force, fallback=PYMESHLAB)


def save_mesh_like(loaded: LoadedMesh, V_new: np.ndarray, out_path: str | os.PathLike, *,
                   force: bool = False) -> Path:
    """``meshmark.formats.save_mesh_like`` with pymeshlab for the other formats: only the
    vertex positions change; quads, UVs and everything else in the file are kept."""
    return formats.save_mesh_like(loaded, V_new, out_path, force=force, fallback=PYMESHLAB)
