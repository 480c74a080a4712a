"""pymeshlab-style filters: watermark embedding and verification over a ``MeshSet``.

They behave like pymeshlab's own filters: they take the ``MeshSet`` first and keyword
parameters, work on its layers, and return a ``dict`` (as the ``get_*`` filters do).
Mesh data crosses into the core as ``(V (m,3) float64, F (t,3) int64)``; see
``docs/CONTRACTS.md``.

Example::

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh("cow.obj")
    info = embed_watermark(ms, key_path="cow.key.json", seed=7)
    ms.save_current_mesh("cow_wm.ply")
    res = verify_watermark(ms, original_id=0, suspect_id=info["layer_id"],
                           key_path="cow.key.json")
    res["present"]  # True

Note that pymeshlab's own loader drops vertices with NaN coordinates and faces with
out-of-range indices without a word (measured on pymeshlab 2025.7); load files with
``meshlab_filters.io.load_mesh`` and ``arrays_to_mesh`` when that matters.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pymeshlab

import meshmark
from meshmark import defaults
from meshmark.errors import FileError, MeshError, MeshmarkError, ParameterError
from meshmark.files import check_target
from meshmark.params import check_threshold

__all__ = ["arrays_to_mesh", "embed_watermark", "embed_watermark_all_layers", "layer_key_name",
           "mesh_to_arrays", "verify_watermark"]


def mesh_to_arrays(mesh: pymeshlab.Mesh) -> tuple[np.ndarray, np.ndarray]:
    """(V (m,3) float64, F (t,3) int64) of a pymeshlab mesh, in its vertex order.

    A mesh with deleted elements (not compact) is compacted first, as pymeshlab refuses
    to export the matrices of a non-compact mesh.
    """
    if not mesh.is_compact():
        mesh.compact()
    V = np.array(mesh.vertex_matrix(), dtype=np.float64).reshape(-1, 3)
    F = np.array(mesh.face_matrix(), dtype=np.int64).reshape(-1, 3)
    return V, F


def arrays_to_mesh(V: np.ndarray, F: np.ndarray, *, like: pymeshlab.Mesh | None = None
                   ) -> pymeshlab.Mesh:
    """A pymeshlab mesh of positions V (m,3) and triangles F (t,3).

    With ``like`` (a mesh of the same m vertices and t faces), its per-vertex and
    per-face colours, per-vertex scalar (quality), and per-vertex / per-wedge texture
    coordinates are copied over, so only the positions differ.
    """
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F)
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"vertices must be an (m, 3) array, got shape {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3:
        raise MeshError(f"faces must be a (t, 3) array, got shape {F.shape}")
    if F.size and (F.min() < 0 or F.max() >= len(V)):
        raise MeshError(f"face indices out of range 0..{len(V) - 1}")
    if F.size and F.max() >= 2**31:
        raise MeshError("too many vertices for pymeshlab's int32 face indices")
    kwargs: dict[str, np.ndarray] = {}
    if like is not None and like.vertex_number() == len(V) and like.face_number() == len(F):
        if like.has_vertex_color():
            kwargs["v_color_matrix"] = like.vertex_color_matrix()
        if like.has_face_color():
            kwargs["f_color_matrix"] = like.face_color_matrix()
        if like.has_vertex_scalar():
            kwargs["v_scalar_array"] = like.vertex_scalar_array()
        if like.has_vertex_tex_coord():
            kwargs["v_tex_coords_matrix"] = like.vertex_tex_coord_matrix()
        if like.has_wedge_tex_coord():
            kwargs["w_tex_coords_matrix"] = like.wedge_tex_coord_matrix()
    return pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32), **kwargs)


def _layer(ms: pymeshlab.MeshSet, mesh_id: int, what: str) -> pymeshlab.Mesh:
    if not ms.mesh_id_exists(int(mesh_id)):
        raise MeshError(f"{what}: the MeshSet has no mesh with id {mesh_id}")
    return ms.mesh(int(mesh_id))


def _one_error(fn: Callable[..., Any]) -> Callable[..., Any]:
    """The filters' error rule: every failure is a MeshmarkError with a one-line message
    (a file error is a FileError; anything unexpected an ``internal error``), like the
    command line's exit 2/3."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except MeshmarkError:
            raise
        except OSError as exc:
            names = " ".join(str(n) for n in (exc.filename, exc.filename2) if n is not None)
            raise FileError(f"cannot access {names}: {exc.strerror or exc}".replace(
                "access :", "access:")) from exc
        except Exception as exc:  # noqa: BLE001 - the filters raise MeshmarkError only
            raise MeshmarkError(f"internal error: {type(exc).__name__}: {exc}") from exc

    return wrapper


@_one_error
def embed_watermark(ms: pymeshlab.MeshSet, *, key_path: str | os.PathLike,
                    seed: int | None = None,
                    bits: int = defaults.DEFAULT_BITS, message: str | None = None,
                    strength: float | None = None, max_mrms: float | None = None,
                    patch_size: int = defaults.DEFAULT_PATCH_SIZE,
                    band: float = defaults.DEFAULT_BAND, scheme: str = defaults.DEFAULT_SCHEME,
                    adaptive: bool = False, tangent: float | None = None,
                    force: bool = False) -> dict[str, Any]:
    """Watermark the current mesh into a new layer and save the key.

    The current mesh is left unchanged; a copy with watermarked vertex positions (same
    vertex order and faces, colours and texture coordinates copied) is added as
    "<name> (watermarked)" and becomes the current mesh. The key is written atomically
    to ``key_path`` (never over an existing file unless ``force``). The layer is added
    only after the key is saved, so a failure leaves the MeshSet as it was.

    pymeshlab triangulates polygons when it loads a file: to write the marked mesh with
    its quads, UVs and everything else kept, save it with
    ``meshlab_filters.io.save_mesh_like(load_mesh(path), V_w, out)`` instead of
    ``ms.save_current_mesh``.

    Args:
        ms: the MeshSet; its current mesh is the original.
        key_path: where the JSON key goes.
        seed: the secret seed; None (the default) draws a fresh secret one, recorded in
            the key (and returned). Give one only for reproducible tests.
        bits, message, patch_size, band, scheme, adaptive, tangent: see
            ``meshmark.embed`` (out-of-range values raise ParameterError naming the range).
        strength: α as a fraction of the bounding-box diagonal; None = the core default.
        max_mrms: instead of ``strength``, the strongest mark whose MRMS (% of the bbox
            diagonal) stays within this budget.
        force: overwrite an existing key file.

    Returns:
        dict with ``layer_id`` (new mesh id), ``original_id``, ``key_path``, ``bits``,
        ``alpha`` (absolute strength, mesh units), ``strength``, ``scheme``, ``seed``,
        ``patches``, ``message`` and ``mrms`` (the measured MRMS with ``max_mrms``).

    Raises:
        MeshmarkError (MeshError, PayloadError, FileError, ...): bad mesh, payload too
        large for the mesh, key file exists (pass ``force=True``), ...
    """
    from meshmark.usecases import embed_and_save

    check_target(key_path, force=force)  # before the (expensive) embedding
    if ms.mesh_number() == 0:
        raise MeshError("embed_watermark: the MeshSet is empty (load a mesh first)")
    original_id = ms.current_mesh_id()
    mesh = ms.current_mesh()
    V, F = mesh_to_arrays(mesh)
    budget = None
    if max_mrms is not None:
        from meshlab_filters.budget import mrms_budget

        budget = mrms_budget(max_mrms)

    def add_layer(outcome: Any) -> int:
        name = mesh.label() or "mesh"
        ms.add_mesh(arrays_to_mesh(outcome.V_w, F, like=mesh),
                    mesh_name=f"{name} (watermarked)", set_as_current=True)
        return int(ms.current_mesh_id())

    outcome = embed_and_save(V, F, key_path=key_path, strength=strength, budget=budget,
                             force=force, after=add_layer, seed=seed, bits=bits,
                             message=message, patch_size=patch_size, band=band, scheme=scheme,
                             adaptive=adaptive or None, tangent=tangent)
    return _embed_info(outcome.key, outcome.after, original_id, key_path, outcome.distortion)


def _embed_info(key: meshmark.Key, layer_id: int, original_id: int,
                key_path: str | os.PathLike, mrms: float | None) -> dict[str, Any]:
    """What the embed filters return for one layer."""
    return {
        "layer_id": int(layer_id),
        "original_id": int(original_id),
        "key_path": str(Path(key_path)),
        "bits": int(key.bits),
        "alpha": float(key.alpha),
        "strength": float(key.strength),
        "scheme": key.scheme,
        "seed": int(key.seed),
        "patches": int(key.n_patches),
        "message": key.message,
        "mrms": mrms,
    }


def _layer_ids(ms: pymeshlab.MeshSet) -> list[int]:
    """The ids of every layer, in id order (ids are not renumbered after a deletion)."""
    ids, i = [], 0
    while len(ids) < ms.mesh_number():
        if ms.mesh_id_exists(i):
            ids.append(i)
        i += 1
    return ids


def layer_key_name(label: str, mesh_id: int) -> str:
    """Key file name of a layer: its label without a file extension (``cow.obj`` ->
    ``cow.key.json``), characters a file name cannot hold replaced by ``_``; a layer
    without a label is ``layer<id>.key.json``."""
    stem = label.rsplit(".", 1)[0] if "." in label.lstrip(".") else label
    stem = "".join("_" if c in '/\\:*?"<>|\0' else c for c in stem).strip().lstrip(".")
    return f"{stem or f'layer{mesh_id}'}.key.json"


@_one_error
def embed_watermark_all_layers(ms: pymeshlab.MeshSet, *, key_dir: str | os.PathLike,
                               seed: int | None = None, strength: float | None = None,
                               max_mrms: float | None = None, force: bool = False,
                               **options: Any) -> list[dict[str, Any]]:
    """Watermark every layer of the MeshSet, one key per layer, all or nothing.

    Each layer present when the filter is called gets its own key,
    ``key_dir/<layer label>.key.json`` (:func:`layer_key_name`), and a watermarked copy
    added as "<label> (watermarked)", as :func:`embed_watermark` does for the current
    one. Every key is checked before the first embedding (existing files need
    ``force``; two layers whose keys would share a name are refused), the keys are
    written through one :class:`meshmark.files.FileSet` after every layer is marked, and
    the layers are added only then: a failure anywhere (a layer too small for the
    payload, a key that cannot be written) leaves no key and the MeshSet as it was.

    Args:
        ms: the MeshSet; every layer is an original.
        key_dir: an existing folder for the keys.
        seed: secret seed of the first layer, the next layers get seed + 1, + 2, ...
            (a different watermark each); None (the default): a fresh secret seed per
            layer, recorded in its key.
        strength, max_mrms, force: as for :func:`embed_watermark`.
        options: the rest of :func:`embed_watermark`'s options (bits, message,
            patch_size, band, scheme, adaptive, tangent).

    Returns:
        one dict per layer, in layer order, with :func:`embed_watermark`'s fields.
    """
    from meshmark.files import FileSet
    from meshmark.watermark import prepare_mark

    if strength is not None and max_mrms is not None:
        raise ParameterError("give a strength or max_mrms, not both")
    ids = _layer_ids(ms)
    if not ids:
        raise MeshError("embed_watermark_all_layers: the MeshSet is empty (load a mesh first)")
    folder = Path(key_dir)
    if not folder.is_dir():
        raise FileError(f"cannot write the keys: folder {folder} does not exist")
    files = FileSet(force=force)
    paths: dict[int, Path] = {}
    for i in ids:  # before the (expensive) embeddings
        paths[i] = folder / layer_key_name(ms.mesh(i).label(), i)
        files.check(paths[i])
    folded = [p.name.casefold() for p in paths.values()]
    if len(set(folded)) < len(folded):
        twice = next(p for p in paths.values() if folded.count(p.name.casefold()) > 1)
        raise FileError(f"two layers would write the key {twice} (give them other labels)")
    budget = None
    if max_mrms is not None:
        from meshlab_filters.budget import mrms_budget

        budget = mrms_budget(max_mrms)
    if options.get("adaptive") is False:
        options["adaptive"] = None
    marked = []
    for n, i in enumerate(ids):
        V, F = mesh_to_arrays(ms.mesh(i))
        layer_seed = None if seed is None else int(seed) + n  # None: the core draws one
        prepared = prepare_mark(V, F, seed=layer_seed, **options)
        mrms = None
        if budget is not None:
            strength_i, mrms = budget(prepared)
        else:
            strength_i = defaults.DEFAULT_STRENGTH if strength is None else strength
        V_w, key = prepared.apply(strength_i)
        marked.append((i, F, V_w, key, mrms))
    added: list[int] = []
    with files:
        for i, _, _, key, _ in marked:
            files.add_bytes(paths[i], key.to_json())
        files.commit()
        try:
            for i, F, V_w, _, _ in marked:
                mesh = ms.mesh(i)
                ms.add_mesh(arrays_to_mesh(V_w, F, like=mesh),
                            mesh_name=f"{mesh.label() or 'mesh'} (watermarked)",
                            set_as_current=True)
                added.append(int(ms.current_mesh_id()))
        except BaseException:  # the keys go (FileSet), and so do the layers added so far
            for layer in reversed(added):
                ms.set_current_mesh(layer)
                ms.delete_current_mesh()
            raise
    return [_embed_info(key, layer, i, paths[i], mrms)
            for (i, _, _, key, mrms), layer in zip(marked, added, strict=True)]


@_one_error
def verify_watermark(ms: pymeshlab.MeshSet, *, original_id: int, suspect_id: int,
                     key_path: str | os.PathLike, threshold: float | None = None,
                     max_false_positive: float = defaults.DEFAULT_MAX_FALSE_POSITIVE,
                     report_path: str | os.PathLike | None = None,
                     force: bool = False) -> dict[str, Any]:
    """Is the key's watermark in layer ``suspect_id``, given the original in ``original_id``?

    The suspect may have been attacked (any connectivity, pose, scale); the core
    registers and resamples it onto the original. Layers are not modified.

    The verdict: present when the false-alarm probability is at most
    ``max_false_positive`` (default 1e-6); with ``threshold`` the paper's rule instead
    (bit correlation at least ``threshold``).
    report_path: also write the HTML verification report there (``meshmark.report``;
    needs jinja2 and matplotlib); the key file is hashed in its record (the layers have
    no files). force: replace an existing report.

    Returns:
        ``meshmark.VerifyResult.to_dict()``: ``present``, ``false_alarm_probability``,
        ``statistic``, ``decision_rule``, ``correlation``, ``threshold``, ``bits``,
        ``bit_errors``, ``false_positive_probability``, ``message``, ...; with
        ``report_path`` also ``report`` (its path).

    Raises:
        MeshError: no such layer; KeyFormatError: missing or corrupt key;
        KeyMismatchError: the key belongs to another original; FileError: the report
        cannot be written (checked before verifying).
    """
    if threshold is not None:
        threshold = check_threshold(threshold)  # before any work
    if report_path is not None:  # before verifying
        from meshmark.report import require

        require("jinja2", "matplotlib")
        check_target(report_path, force=force)
    key = meshmark.Key.load(Path(key_path))  # KeyFormatError if missing or corrupt
    V0, F0 = mesh_to_arrays(_layer(ms, original_id, "original_id"))
    Vs, Fs = mesh_to_arrays(_layer(ms, suspect_id, "suspect_id"))
    result = meshmark.verify(V0, F0, Vs, Fs, key, threshold=threshold,
                             max_false_positive=max_false_positive)
    doc = result.to_dict()
    if report_path is not None:
        from meshmark.report import report_from_verify

        info = report_from_verify(report_path, V_original=V0, F_original=F0, V_suspect=Vs,
                                  F_suspect=Fs, key=key, result=result, force=force,
                                  files={"key": key_path})
        doc["report"] = info["path"]
    return doc
