"""Python API of the add-on: watermark and verify Blender objects from scripts.

This is the thin layer between Blender and the meshmark core: it converts objects to
``(V, F)`` arrays (``meshdata``), calls ``meshmark.embed`` / ``meshmark.verify``, and
writes positions back. The operators and panels call these functions; headless
scripts may call them directly (see docs/BLENDER.md)::

    from bl_ext.user_default.meshmark import api     # installed extension
    result = api.embed_object(obj, key_path="/tmp/suzanne.key.json", seed=7)
    verdict = api.verify_object(suspect, key_path="/tmp/suzanne.key.json")
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import bpy
import numpy as np

from . import meshdata
from .core_loader import core_defaults, core_module, load_core

ORIGINALS_COLLECTION = "meshmark originals"
#: Custom properties left on a watermarked object, read back by verification.
PROP_KEY = "meshmark_key"
PROP_ORIGINAL_FILE = "meshmark_original_file"
PROP_ORIGINAL_OBJECT = "meshmark_original_object"

Progress = Callable[[int, int], None]
DEFAULTS = core_defaults()


@dataclass
class EmbedResult:
    """What ``embed_object`` did."""

    object_name: str
    key_path: str
    original_path: str
    original_object: str | None
    n_vertices: int
    n_triangles: int
    bits: int
    max_displacement: float
    key: Any = field(repr=False, default=None)


def resolve_path(path: str) -> str:
    """Absolute filesystem path of a Blender path (``//`` = next to the .blend file)."""
    if not path:
        return ""
    return str(Path(bpy.path.abspath(path)).expanduser().resolve())


def original_path_for_key(key_path: str | Path) -> Path:
    """Where the unwatermarked original is kept: ``NAME.original.obj`` beside ``NAME.json``."""
    key_path = Path(key_path)
    stem = key_path.name[: -len(key_path.suffix)] if key_path.suffix else key_path.name
    return key_path.with_name(stem + ".original.obj")


def default_key_path(obj: bpy.types.Object) -> str:
    """``//<object>.meshmark.json`` next to the saved .blend file; '' if it is unsaved."""
    if not bpy.data.filepath:
        return ""
    return resolve_path(f"//{bpy.path.clean_name(obj.name)}.meshmark.json")


def _keep_original_object(obj: bpy.types.Object, scene: bpy.types.Scene) -> bpy.types.Object:
    """Copy ``obj`` (with its own copy of the mesh) into the hidden originals collection."""
    coll = bpy.data.collections.get(ORIGINALS_COLLECTION)
    if coll is None:
        coll = bpy.data.collections.new(ORIGINALS_COLLECTION)
        coll.hide_render = True
        coll.hide_viewport = True
    if scene.collection.children.get(coll.name) is None:
        scene.collection.children.link(coll)
    copy = obj.copy()
    copy.data = obj.data.copy()
    copy.name = f"{obj.name}.meshmark_original"
    copy.data.name = copy.name
    for key in (PROP_KEY, PROP_ORIGINAL_FILE, PROP_ORIGINAL_OBJECT):
        if key in copy:
            del copy[key]
    copy.hide_viewport = True
    copy.hide_render = True
    copy.hide_select = True
    coll.objects.link(copy)
    return copy


def embed_object(obj: bpy.types.Object, *, key_path: str, seed: int = 0,
                 bits: int = DEFAULTS.DEFAULT_BITS, message: str | None = None,
                 strength: float | None = None, patch_size: int = DEFAULTS.DEFAULT_PATCH_SIZE,
                 band: float = DEFAULTS.DEFAULT_BAND, scheme: str = DEFAULTS.DEFAULT_SCHEME,
                 tangential: bool = True,
                 keep_original_object: bool = False, overwrite: bool = False,
                 scene: bpy.types.Scene | None = None,
                 progress: Progress | None = None) -> EmbedResult:
    """Watermark ``obj`` in place (local coordinates) and save the key and the original.

    The key is written to ``key_path`` and the unwatermarked mesh (the loop triangles,
    exact float64 text) to ``original_path_for_key(key_path)``; with
    ``keep_original_object`` a hidden copy also goes into the "meshmark originals"
    collection. An existing key or original file is an error unless ``overwrite``
    (a lost key cannot be recovered). Nothing is changed when anything fails: the core's
    embed use case writes both files all or nothing, and the vertex positions are set
    only after that.
    ``strength=None`` uses the core's default. ``tangential`` False keeps the meshmark
    scheme's displacement purely along the normals (``tangent=0`` in the core).
    Raises ``meshmark.errors.MeshmarkError`` (``InputError`` for an unusable object) or
    ``OSError`` with a user-facing message.
    """
    usecases, formats = core_module("usecases"), core_module("formats")
    mesh = meshdata.check_mesh_object(obj)
    key_file = resolve_path(key_path)
    if not key_file:
        raise meshdata.not_usable(
            "Set a key file path (or save the .blend file to use the default next to it)"
        )
    original_file = original_path_for_key(key_file)
    if not overwrite:  # the use case refuses too; this says what to do in Blender's terms
        for path in (Path(key_file), original_file):
            if path.exists():
                raise meshdata.not_usable(
                    f"{path} already exists: choose another key file or enable Overwrite"
                )
    V, F = meshdata.mesh_to_arrays(mesh)
    kwargs: dict[str, Any] = dict(seed=int(seed), patch_size=int(patch_size),
                                  band=float(band), scheme=scheme)
    if message:
        kwargs["message"] = message
    else:
        kwargs["bits"] = int(bits)
    if not tangential and scheme == "meshmark":
        kwargs["tangent"] = 0.0

    def apply_to_object(outcome: Any) -> bpy.types.Object | None:
        kept = None
        if keep_original_object:
            kept = _keep_original_object(obj, scene or bpy.context.scene)
        meshdata.set_positions(mesh, np.asarray(outcome.V_w, dtype=np.float64))
        obj[PROP_KEY] = key_file
        obj[PROP_ORIGINAL_FILE] = str(original_file)
        if kept is not None:
            obj[PROP_ORIGINAL_OBJECT] = kept.name
        return kept

    outcome = usecases.embed_and_save(
        V, F, key_path=key_file,
        outputs=[usecases.Output(original_file,
                                 lambda _V_w: formats.mesh_writer(V, F, original_file))],
        strength=strength if strength is not None and strength > 0 else None,
        force=overwrite, after=apply_to_object, progress=progress, **kwargs)
    V_w, kept = outcome.V_w, outcome.after
    return EmbedResult(
        object_name=obj.name, key_path=key_file, original_path=str(original_file),
        original_object=kept.name if kept is not None else None,
        n_vertices=len(V), n_triangles=len(F), bits=int(getattr(outcome.key, "bits", 0) or 0),
        max_displacement=float(np.abs(V_w - V).max()) if len(V) else 0.0, key=outcome.key,
    )


def find_original(suspect: bpy.types.Object | None, key_file: str, *,
                  original_object: bpy.types.Object | None = None,
                  original_path: str = "") -> tuple[np.ndarray, np.ndarray, str]:
    """The original mesh as ``(V, F, description)``.

    Order of preference: an explicit ``original_object``; an explicit
    ``original_path`` (OBJ/OFF/PLY); the file saved next to the key at embedding
    (``*.original.obj``); the hidden original object recorded on the suspect.
    """
    if original_object is not None:
        V, F = meshdata.object_to_arrays(original_object, "original object")
        return V, F, f"object '{original_object.name}'"
    if original_path:
        path = resolve_path(original_path)
        mesh = core_module("formats").load_mesh(path)
        return mesh.V, mesh.F, f"file {Path(path).name}"
    beside_key = original_path_for_key(key_file)
    if beside_key.is_file():
        mesh = core_module("formats").load_mesh(beside_key)
        return mesh.V, mesh.F, f"file {beside_key.name}"
    name = suspect.get(PROP_ORIGINAL_OBJECT) if suspect is not None else None
    if name and bpy.data.objects.get(name) is not None:
        ob = bpy.data.objects[name]
        V, F = meshdata.object_to_arrays(ob, "original object")
        return V, F, f"object '{ob.name}'"
    raise meshdata.not_usable(
        f"No original: choose the original object or file ({beside_key.name} "
        "is not next to the key)"
    )


def verify_object(suspect: bpy.types.Object, *, key_path: str = "",
                  original_object: bpy.types.Object | None = None,
                  original_path: str = "", threshold: float = DEFAULTS.DEFAULT_THRESHOLD,
                  progress: Progress | None = None) -> Any:
    """Check whether ``suspect`` carries the watermark of ``key_path``.

    Returns the core's ``meshmark.VerifyResult`` (``present``, ``correlation``,
    ``bit_errors``, ``false_positive_probability``, ``message``, ...). An empty
    ``key_path`` falls back to the key recorded on the suspect at embedding.
    """
    core = load_core()
    meshdata.check_mesh_object(suspect, "suspect object")
    key_file = resolve_path(key_path) if key_path else str(suspect.get(PROP_KEY, ""))
    if not key_file:
        raise meshdata.not_usable("Set the key file path")
    if not Path(key_file).is_file():
        raise meshdata.not_usable(f"Key file not found: {key_file}")
    V_o, F_o, _ = find_original(suspect, key_file, original_object=original_object,
                                original_path=original_path)
    V_s, F_s = meshdata.object_to_arrays(suspect, "suspect object")
    key = core.Key.load(key_file)
    return core.verify(V_o, F_o, V_s, F_s, key, threshold=float(threshold), progress=progress)
