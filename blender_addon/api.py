"""Python API of the add-on: watermark and verify Blender objects from scripts.

This is the thin layer between Blender and the meshmark core: it converts objects to
``(V, F)`` arrays (``meshdata``), calls ``meshmark.embed`` / ``meshmark.verify``, and
writes positions back. The operators and panels call these functions; headless
scripts may call them directly (see docs/BLENDER.md)::

    from bl_ext.user_default.meshmark import api     # installed extension
    result = api.embed_object(obj, key_path="/tmp/suzanne.key.json", seed=7)
    results = api.embed_objects(bpy.context.selected_objects, key_dir="/tmp/keys")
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


def embed_object(obj: bpy.types.Object, *, key_path: str, seed: int | None = None,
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
    ``seed`` None or 0 draws a fresh secret seed (recorded in the key; ``result.key.seed``).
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
    kwargs = _embed_options(seed, bits, message, patch_size, band, scheme, tangential)

    def apply_to_object(outcome: Any) -> bpy.types.Object | None:
        return _mark_object(obj, mesh, outcome.V_w, key_file, original_file,
                            keep_original_object, scene)

    outcome = usecases.embed_and_save(
        V, F, key_path=key_file,
        outputs=[usecases.Output(original_file,
                                 lambda _V_w: formats.mesh_writer(V, F, original_file))],
        strength=strength if strength is not None and strength > 0 else None,
        force=overwrite, after=apply_to_object, progress=progress, **kwargs)
    return _result(obj, V, F, outcome.V_w, outcome.key, key_file, original_file,
                   outcome.after)


def _embed_options(seed: int | None, bits: int, message: str | None, patch_size: int,
                   band: float, scheme: str, tangential: bool) -> dict[str, Any]:
    """The core's embed keyword arguments of the add-on's settings."""
    # no seed (or the panel's 0, "random"): the core draws a fresh secret one and records
    # it in the key; a fixed default would let anyone regenerate the watermark
    kwargs: dict[str, Any] = dict(seed=int(seed) if seed else None, patch_size=int(patch_size),
                                  band=float(band), scheme=scheme)
    if message:
        kwargs["message"] = message
    else:
        kwargs["bits"] = int(bits)
    if not tangential and scheme == "meshmark":
        kwargs["tangent"] = 0.0
    return kwargs


def _mark_object(obj: bpy.types.Object, mesh: bpy.types.Mesh, V_w: np.ndarray, key_file: str,
                 original_file: Path, keep_original_object: bool,
                 scene: bpy.types.Scene | None) -> bpy.types.Object | None:
    """Move ``obj``'s vertices to V_w (m, 3) and record its key and original on it;
    returns the hidden copy of the original (``keep_original_object``) or None."""
    kept = None
    if keep_original_object:
        kept = _keep_original_object(obj, scene or bpy.context.scene)
    meshdata.set_positions(mesh, np.asarray(V_w, dtype=np.float64))
    obj[PROP_KEY] = key_file
    obj[PROP_ORIGINAL_FILE] = str(original_file)
    if kept is not None:
        obj[PROP_ORIGINAL_OBJECT] = kept.name
    return kept


def _result(obj: bpy.types.Object, V: np.ndarray, F: np.ndarray, V_w: np.ndarray, key: Any,
            key_file: str, original_file: Path, kept: bpy.types.Object | None) -> EmbedResult:
    return EmbedResult(
        object_name=obj.name, key_path=key_file, original_path=str(original_file),
        original_object=kept.name if kept is not None else None,
        n_vertices=len(V), n_triangles=len(F), bits=int(getattr(key, "bits", 0) or 0),
        max_displacement=float(np.abs(V_w - V).max()) if len(V) else 0.0, key=key,
    )


def embed_objects(objects: list[bpy.types.Object], *, key_dir: str, seed: int | None = None,
                  bits: int = DEFAULTS.DEFAULT_BITS, message: str | None = None,
                  strength: float | None = None, patch_size: int = DEFAULTS.DEFAULT_PATCH_SIZE,
                  band: float = DEFAULTS.DEFAULT_BAND, scheme: str = DEFAULTS.DEFAULT_SCHEME,
                  tangential: bool = True, keep_original_object: bool = False,
                  overwrite: bool = False, scene: bpy.types.Scene | None = None,
                  progress: Progress | None = None) -> list[EmbedResult]:
    """Watermark several mesh objects at once, each with its own key, all or nothing.

    Object ``NAME`` gets the key ``key_dir/NAME.meshmark.json`` and its original
    ``key_dir/NAME.meshmark.original.obj`` (names cleaned as ``default_key_path`` does),
    and the seed ``seed + i`` (i: its place in ``objects``), so that every object
    carries another watermark; without a seed (None or the panel's 0) each gets a fresh
    secret one. Every object and target is checked first; the marks are
    computed, then every file is written through one ``meshmark.files.FileSet``, and
    the objects are changed only after that: a failure anywhere leaves no file and no
    object changed. Other options as for :func:`embed_object`.
    """
    watermark, files_mod, formats = (core_module("watermark"), core_module("files"),
                                     core_module("formats"))
    folder = resolve_path(key_dir)
    if not folder or not Path(folder).is_dir():
        raise meshdata.not_usable(f"Key folder not found: {key_dir or '(not set)'}")
    if not objects:
        raise meshdata.not_usable("Select at least one mesh object")
    files = files_mod.FileSet(force=overwrite)
    plans, meshes, names = [], {}, set()
    for i, obj in enumerate(objects):  # every check before the first (slow) embedding
        mesh = meshdata.check_mesh_object(obj)
        if mesh.name in meshes:
            raise meshdata.not_usable(f"'{obj.name}' and '{meshes[mesh.name]}' share one mesh: "
                                      "make it single-user to mark them separately")
        meshes[mesh.name] = obj.name
        stem = bpy.path.clean_name(obj.name)
        if stem.casefold() in names:
            raise meshdata.not_usable(f"Two objects would share the key {stem}.meshmark.json")
        names.add(stem.casefold())
        key_file = str(Path(folder) / f"{stem}.meshmark.json")
        original_file = original_path_for_key(key_file)
        for path in (Path(key_file), original_file):
            if path.exists() and not overwrite:
                raise meshdata.not_usable(
                    f"{path} already exists: choose another key folder or enable Overwrite")
            files.check(path)
        plans.append((obj, mesh, key_file, original_file,
                      _embed_options(seed + i if seed else None, bits, message, patch_size,
                                     band, scheme, tangential)))
    marks = []
    for obj, mesh, key_file, original_file, kwargs in plans:
        V, F = meshdata.mesh_to_arrays(mesh)
        prepared = watermark.prepare_mark(V, F, progress=progress, **kwargs)
        V_w, key = prepared.apply(strength if strength else DEFAULTS.DEFAULT_STRENGTH)
        marks.append((obj, mesh, key_file, original_file, V, F, V_w, key))
    results: list[EmbedResult] = []
    with files:
        for _, _, key_file, original_file, V, F, _, key in marks:
            files.add(original_file, formats.mesh_writer(V, F, original_file))
            files.add_bytes(key_file, key.to_json())
        files.commit()
        # (object, mesh, positions before, custom properties before, kept copy)
        changed: list[list[Any]] = []
        try:
            for obj, mesh, key_file, original_file, V, F, V_w, key in marks:
                props = {k: obj[k] for k in (PROP_KEY, PROP_ORIGINAL_FILE,
                                             PROP_ORIGINAL_OBJECT) if k in obj}
                changed.append([obj, mesh, meshdata.mesh_positions(mesh), props, None])
                kept = _mark_object(obj, mesh, V_w, key_file, original_file,
                                    keep_original_object, scene)
                changed[-1][4] = kept
                results.append(_result(obj, V, F, V_w, key, key_file, original_file, kept))
        except BaseException:  # the files go (FileSet); put the objects back as they were
            for obj, mesh, V_before, props, kept in reversed(changed):
                meshdata.set_positions(mesh, V_before)
                for k in (PROP_KEY, PROP_ORIGINAL_FILE, PROP_ORIGINAL_OBJECT):
                    if k in props:
                        obj[k] = props[k]
                    elif k in obj:
                        del obj[k]
                if kept is not None:
                    bpy.data.objects.remove(kept)
            raise
    return results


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
                  original_path: str = "", threshold: float | None = None,
                  max_false_positive: float = DEFAULTS.DEFAULT_MAX_FALSE_POSITIVE,
                  progress: Progress | None = None) -> Any:
    """Check whether ``suspect`` carries the watermark of ``key_path``.

    Present when the false-alarm probability is at most ``max_false_positive``; with a
    ``threshold``, by the paper's rule (bit correlation at least ``threshold``).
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
    return core.verify(V_o, F_o, V_s, F_s, key,
                       threshold=None if threshold is None else float(threshold),
                       max_false_positive=float(max_false_positive), progress=progress)
