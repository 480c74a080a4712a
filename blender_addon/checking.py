"""Verification for Blender objects: one suspect (``verify_object``, optionally with the
HTML report of ``meshmark verify --report``) or several (``verify_objects``, one row
each). The suspect is read with its modifiers applied on the fly."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import bpy
import numpy as np

from . import meshdata
from .common import (
    DEFAULTS,
    PROP_ORIGINAL_OBJECT,
    Progress,
    key_file_of,
    original_path_for_key,
    resolve_path,
)
from .core_loader import CoreUnavailableError, core_error_types, core_module, load_core


@dataclass
class VerifyRow:
    """One suspect of ``verify_objects``: its verdict, or the error that stopped it."""

    object_name: str
    result: Any = None       # meshmark.VerifyResult, or None when it failed
    error: str | None = None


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


def report_unavailable() -> str:
    """Why this Blender cannot write the HTML report ('' when it can): the report needs
    the core's ``report`` package and jinja2 + matplotlib (bundled wheels)."""
    try:
        reason = core_module("report").unavailable()
    except Exception as exc:  # noqa: BLE001 - the report package itself did not load
        reason = f"{type(exc).__name__}: {exc}"
    if not reason:
        return ""
    return ("Save Report needs jinja2 and matplotlib, which this Blender's Python cannot "
            f"import ({reason}); install the meshmark extension zip built for this "
            "platform and Blender, which bundles them")


def verify_object(suspect: bpy.types.Object, *, key_path: str = "",
                  original_object: bpy.types.Object | None = None,
                  original_path: str = "", threshold: float | None = None,
                  max_false_positive: float = DEFAULTS.DEFAULT_MAX_FALSE_POSITIVE,
                  report_path: str = "", overwrite_report: bool = False,
                  progress: Progress | None = None,
                  solved: dict[tuple[str, str], Any] | None = None) -> Any:
    """Check whether ``suspect`` carries the watermark of ``key_path``.

    Present when the false-alarm probability is at most ``max_false_positive``; with a
    ``threshold``, by the paper's rule (bit correlation at least ``threshold``).
    The suspect is read with its modifiers applied (``meshdata.evaluated_arrays``:
    ``evaluated_get``, shape keys at their rest pose).
    Returns the core's ``meshmark.VerifyResult`` (``present``, ``correlation``,
    ``bit_errors``, ``false_positive_probability``, ``message``, ...). An empty
    ``key_path`` falls back to the key recorded on the suspect at embedding.
    ``report_path``: also write the HTML report of ``meshmark verify --report``
    (``meshmark.report.report_from_verify``; an existing file needs
    ``overwrite_report``); checked before the verification runs.
    ``solved``: the original's band bases already solved, by (key file, original), shared
    by the suspects of one ``verify_objects`` call (``meshmark.bases_cache``).
    """
    core = load_core()
    meshdata.check_mesh_object(suspect, "suspect object", allow_modifiers=True)
    key_file = key_file_of(suspect, key_path)
    if not key_file:
        raise meshdata.not_usable("Set the key file path")
    if not Path(key_file).is_file():
        raise meshdata.not_usable(f"Key file not found: {key_file}")
    report_file = resolve_path(report_path)
    if report_file:
        reason = report_unavailable()
        if reason:
            raise CoreUnavailableError(reason)
        if Path(report_file).exists() and not overwrite_report:  # in Blender's terms
            raise meshdata.not_usable(f"{report_file} already exists: choose another file "
                                      "or overwrite it")
        core_module("files").check_target(report_file, force=overwrite_report)
    V_o, F_o, where = find_original(suspect, key_file, original_object=original_object,
                                    original_path=original_path)
    V_s, F_s = meshdata.evaluated_arrays(suspect, "suspect object")
    key = core.Key.load(key_file)
    bases = None
    if solved is not None:  # the original's eigen-solves once for several suspects
        memo = (str(Path(key_file).resolve()), where)
        if memo not in solved:
            solved[memo] = core_module("bases_cache").original_bases(V_o, F_o, key,
                                                                     progress=progress)
        bases = solved[memo]
    result = core.verify(V_o, F_o, V_s, F_s, key,
                         threshold=None if threshold is None else float(threshold),
                         max_false_positive=float(max_false_positive), progress=progress,
                         bases=bases)
    if report_file:
        original_file = None  # hashed in the report's record when it is a file
        if original_path:
            original_file = resolve_path(original_path)
        elif where.startswith("file"):
            original_file = str(original_path_for_key(key_file))
        core_module("report").report_from_verify(
            report_file, V_original=V_o, F_original=F_o, V_suspect=V_s, F_suspect=F_s,
            key=key, result=result, force=overwrite_report,
            files={"original": original_file, "key": key_file})
    return result


def verify_objects(suspects: list[bpy.types.Object], *, key_path: str = "",
                   original_object: bpy.types.Object | None = None,
                   original_path: str = "", threshold: float | None = None,
                   max_false_positive: float = DEFAULTS.DEFAULT_MAX_FALSE_POSITIVE,
                   progress: Progress | None = None) -> list[VerifyRow]:
    """``verify_object`` on each suspect, against the same key and original (an empty
    ``key_path``: each suspect's own recorded key). One row per suspect, in order; a
    suspect that cannot be verified is a row with its ``error`` (an unexpected
    exception: ``internal error: ...``), never the end of the others."""
    rows: list[VerifyRow] = []
    solved: dict[tuple[str, str], Any] = {}  # one solve per (key, original)
    user_errors = (OSError, CoreUnavailableError, *core_error_types())
    for i, suspect in enumerate(suspects):
        step = None if progress is None else (
            lambda done, total, i=i: progress(i * total + done, len(suspects) * total))
        name = getattr(suspect, "name", "(none)")
        try:
            rows.append(VerifyRow(name, result=verify_object(
                suspect, key_path=key_path, original_object=original_object,
                original_path=original_path, threshold=threshold,
                max_false_positive=max_false_positive, progress=step, solved=solved)))
        except user_errors as exc:
            rows.append(VerifyRow(name, error=str(exc)))
        except Exception as exc:  # noqa: BLE001 - a bug on one suspect is still its row
            rows.append(VerifyRow(name, error=f"internal error: {type(exc).__name__}: {exc}"))
    return rows
