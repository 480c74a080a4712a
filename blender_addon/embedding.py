"""Embedding for Blender objects: one object (``embed_object``) or several at once
(``embed_objects``), through the core's embed use case and its distortion budget."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import bpy
import numpy as np

from . import meshdata
from .common import (
    DEFAULTS,
    ORIGINALS_COLLECTION,
    PROP_KEY,
    PROP_ORIGINAL_FILE,
    PROP_ORIGINAL_OBJECT,
    Progress,
    original_path_for_key,
    resolve_path,
)
from .core_loader import core_module


@dataclass
class EmbedResult:
    """What ``embed_object`` did. ``strength``: the relative strength used (chosen by the
    budget with ``max_mrms``); ``mrms``: the MRMS (%) the budget measured, else None."""

    object_name: str
    key_path: str
    original_path: str
    original_object: str | None
    n_vertices: int
    n_triangles: int
    bits: int
    max_displacement: float
    strength: float = DEFAULTS.DEFAULT_STRENGTH
    mrms: float | None = None
    key: Any = field(repr=False, default=None)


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


def _level(strength: float | None, max_mrms: float | None) -> tuple[float | None, Any]:
    """(strength, budget) for the core: an MRMS budget (numpy MRMS, ``meshmark.report``)
    or a strength (None or 0: the core's default)."""
    if max_mrms is not None:
        if strength:
            raise core_module("errors").ParameterError("give a strength or max_mrms, not both")
        return None, core_module("report").mrms_budget(max_mrms)
    return (strength if strength else None), None


def embed_object(obj: bpy.types.Object, *, key_path: str, seed: int | None = None,
                 bits: int = DEFAULTS.DEFAULT_BITS, message: str | None = None,
                 strength: float | None = None, max_mrms: float | None = None,
                 patch_size: int = DEFAULTS.DEFAULT_PATCH_SIZE,
                 band: float = DEFAULTS.DEFAULT_BAND, scheme: str = DEFAULTS.DEFAULT_SCHEME,
                 tangential: bool = True, keep_original_object: bool = False,
                 overwrite: bool = False, scene: bpy.types.Scene | None = None,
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
    ``strength`` None (or 0) uses the core's default (``DEFAULT_STRENGTH``);
    ``max_mrms`` (% of the bounding-box diagonal) instead chooses the strongest mark
    whose MRMS stays within it (``meshmark.report.mrms_budget``, numpy MRMS).
    ``tangential`` False keeps the meshmark scheme's displacement purely along the
    normals (``tangent=0`` in the core).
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
    level, budget = _level(strength, max_mrms)
    V, F = meshdata.mesh_to_arrays(mesh)
    kwargs = _embed_options(seed, bits, message, patch_size, band, scheme, tangential)

    def apply_to_object(outcome: Any) -> bpy.types.Object | None:
        return _mark_object(obj, mesh, outcome.V_w, key_file, original_file,
                            keep_original_object, scene)

    outcome = usecases.embed_and_save(
        V, F, key_path=key_file,
        outputs=[usecases.Output(original_file,
                                 lambda _V_w: formats.mesh_writer(V, F, original_file))],
        strength=level, budget=budget, force=overwrite, after=apply_to_object,
        progress=progress, **kwargs)
    return _result(obj, V, F, outcome.V_w, outcome.key, key_file, original_file,
                   outcome.after, outcome.distortion)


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
            key_file: str, original_file: Path, kept: bpy.types.Object | None,
            mrms: float | None) -> EmbedResult:
    return EmbedResult(
        object_name=obj.name, key_path=key_file, original_path=str(original_file),
        original_object=kept.name if kept is not None else None,
        n_vertices=len(V), n_triangles=len(F), bits=int(getattr(key, "bits", 0) or 0),
        max_displacement=float(np.abs(V_w - V).max()) if len(V) else 0.0,
        strength=float(key.strength), mrms=None if mrms is None else float(mrms), key=key,
    )


def embed_objects(objects: list[bpy.types.Object], *, key_dir: str, seed: int | None = None,
                  bits: int = DEFAULTS.DEFAULT_BITS, message: str | None = None,
                  strength: float | None = None, max_mrms: float | None = None,
                  patch_size: int = DEFAULTS.DEFAULT_PATCH_SIZE,
                  band: float = DEFAULTS.DEFAULT_BAND, scheme: str = DEFAULTS.DEFAULT_SCHEME,
                  tangential: bool = True, keep_original_object: bool = False,
                  overwrite: bool = False, scene: bpy.types.Scene | None = None,
                  progress: Progress | None = None) -> list[EmbedResult]:
    """Watermark several mesh objects at once, each with its own key, all or nothing.

    Object ``NAME`` gets the key ``key_dir/NAME.meshmark.json`` and its original
    ``key_dir/NAME.meshmark.original.obj`` (names cleaned as ``default_key_path`` does),
    and the seed ``seed + i`` (i: its place in ``objects``), so that every object
    carries another watermark; without a seed (None or the panel's 0) each gets a fresh
    secret one. With ``max_mrms`` each object's strength is chosen for its own mesh.
    Every object and target is checked first; the marks are computed, then every file
    is written through one ``meshmark.files.FileSet``, and the objects are changed only
    after that: a failure anywhere leaves no file and no object changed. Other options
    as for :func:`embed_object`.
    """
    watermark, files_mod, formats = (core_module("watermark"), core_module("files"),
                                     core_module("formats"))
    folder = resolve_path(key_dir)
    if not folder or not Path(folder).is_dir():
        raise meshdata.not_usable(f"Key folder not found: {key_dir or '(not set)'}")
    if not objects:
        raise meshdata.not_usable("Select at least one mesh object")
    level, budget = _level(strength, max_mrms)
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
        s, mrms = budget(prepared) if budget else (level or DEFAULTS.DEFAULT_STRENGTH, None)
        V_w, key = prepared.apply(s)
        marks.append((obj, mesh, key_file, original_file, V, F, V_w, key, mrms))
    return _write_and_mark(marks, files, formats, keep_original_object, scene)


def _write_and_mark(marks: list, files: Any, formats: Any, keep_original_object: bool,
                    scene: bpy.types.Scene | None) -> list[EmbedResult]:
    """``embed_objects``' last steps: every file through the one FileSet, then the
    objects; a failure removes the files and puts the objects back."""
    results: list[EmbedResult] = []
    with files:
        for _, _, key_file, original_file, V, F, _, key, _ in marks:
            files.add(original_file, formats.mesh_writer(V, F, original_file))
            files.add_bytes(key_file, key.to_json())
        files.commit()
        # (object, mesh, positions before, custom properties before, kept copy)
        changed: list[list[Any]] = []
        try:
            for obj, mesh, key_file, original_file, V, F, V_w, key, mrms in marks:
                props = {k: obj[k] for k in (PROP_KEY, PROP_ORIGINAL_FILE,
                                             PROP_ORIGINAL_OBJECT) if k in obj}
                changed.append([obj, mesh, meshdata.mesh_positions(mesh), props, None])
                kept = _mark_object(obj, mesh, V_w, key_file, original_file,
                                    keep_original_object, scene)
                changed[-1][4] = kept
                results.append(_result(obj, V, F, V_w, key, key_file, original_file, kept,
                                       mrms))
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
