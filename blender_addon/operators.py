"""Operators ``meshmark.embed`` and ``meshmark.verify``.

Each does its whole job in ``execute()`` (no modal, no invoke-only state), so it runs
the same from the N-panel, from ``bpy.ops.meshmark.embed(...)`` in a headless script,
and from ``blender --background --python``. An argument passed to the operator wins;
an argument left unset is taken from the scene settings (``scene.meshmark``) that the
panels edit.
"""

import math
import sys
import traceback
from pathlib import Path

import bpy
from bpy.props import BoolProperty, StringProperty
from bpy.types import Operator

from . import api, meshdata
from .core_loader import CoreUnavailableError, core_error_types
from .props import embed_properties, verify_properties


def _setting(op: Operator, context: bpy.types.Context, name: str):
    """The operator's value when it was passed, else the scene setting of the same name."""
    if op.properties.is_property_set(name):
        return getattr(op, name)
    return getattr(context.scene.meshmark, name)


def _object(context: bpy.types.Context, name: str, fallback: bpy.types.Object | None):
    """The object called ``name`` (error if missing), or ``fallback`` when name is ''."""
    if not name:
        return fallback
    obj = bpy.data.objects.get(name)
    if obj is None:
        raise meshdata.not_usable(f"No object named '{name}'")
    return obj


def _user_errors() -> tuple[type[BaseException], ...]:
    """Exceptions whose message is meant for the user (reported without a traceback)."""
    base: tuple[type[BaseException], ...] = (CoreUnavailableError, OSError)
    try:
        return base + core_error_types()
    except ImportError:
        return base


class _Progress:
    """``progress(done, total)`` callback driving ``wm.progress_*`` (works headless too)."""

    def __init__(self, wm: bpy.types.WindowManager) -> None:
        self.wm = wm
        self.calls = 0

    def __enter__(self) -> "_Progress":
        self.wm.progress_begin(0, 100)
        return self

    def __call__(self, done: int, total: int) -> None:
        self.calls += 1
        self.wm.progress_update(int(100 * done / max(total, 1)))

    def __exit__(self, *exc: object) -> None:
        self.wm.progress_end()


def _report_failure(op: Operator, exc: BaseException, what: str) -> set[str]:
    """Every failure is one report line and CANCELLED (nothing was changed: the core's
    embed use case writes all or nothing and moves the vertices last). An unexpected
    exception is a bug: reported as an internal error, its traceback printed to the
    console only with Blender's ``--debug``."""
    if isinstance(exc, _user_errors()):
        op.report({"ERROR"}, f"meshmark {what}: {exc}")
    else:
        if bpy.app.debug:
            traceback.print_exc(file=sys.stderr)
        op.report({"ERROR"}, f"meshmark {what}: internal error: {type(exc).__name__}: {exc}")
    return {"CANCELLED"}


def format_probability(p: float) -> str:
    """Short text for a probability that may be far below float32 range."""
    if p is None or (isinstance(p, float) and math.isnan(p)):
        return "n/a"
    return f"{p:.3g}"


class MESHMARK_OT_embed(Operator):
    """Embed an invisible ownership watermark into the mesh (keeps the original and the key)"""

    bl_idname = "meshmark.embed"
    bl_label = "Embed Watermark"
    bl_options = {"REGISTER", "UNDO"}

    __annotations__ = {
        **embed_properties(),
        "object_name": StringProperty(
            name="Object", default="",
            description="Name of the mesh object to watermark (empty: the active object)",
        ),
        "all_selected": BoolProperty(
            name="All Selected", default=False,
            description="Watermark every selected mesh object, each with its own key "
                        "(<object name>.meshmark.json in the key folder), in one undo step; "
                        "if one fails, none is changed",
        ),
        "key_dir": StringProperty(
            name="Key Folder", default="", subtype="DIR_PATH",
            description="With All Selected: folder for the keys and originals (empty: the "
                        "key file's folder, else next to the .blend file)",
        ),
    }

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return context.scene is not None

    def _options(self, context: bpy.types.Context) -> dict:
        """The embedding options shared by one object and all selected ones."""
        use_message = _setting(self, context, "use_message")
        return dict(
            seed=_setting(self, context, "seed"),
            bits=_setting(self, context, "bits"),
            message=_setting(self, context, "message") if use_message else None,
            strength=_setting(self, context, "strength") or None,
            patch_size=_setting(self, context, "patch_size"),
            band=_setting(self, context, "band"),
            scheme=_setting(self, context, "scheme"),
            tangential=_setting(self, context, "tangential"),
            keep_original_object=_setting(self, context, "keep_original_object"),
            overwrite=_setting(self, context, "overwrite"),
            scene=context.scene,
        )

    def _embed_selected(self, context: bpy.types.Context) -> set[str]:
        """``all_selected``: every selected mesh object, one key each (one undo step: one
        operator call)."""
        try:
            objects = [o for o in context.selected_objects if o.type == "MESH"]
            key_path = _setting(self, context, "key_path")
            key_dir = self.key_dir or (str(Path(api.resolve_path(key_path)).parent)
                                       if key_path else ("//" if bpy.data.filepath else ""))
            with _Progress(context.window_manager) as progress:
                results = api.embed_objects(objects, key_dir=key_dir, progress=progress,
                                            **self._options(context))
        except Exception as exc:  # noqa: BLE001 - every failure becomes a report
            return _report_failure(self, exc, "embed")
        context.scene.meshmark.result_valid = False
        self.report({"INFO"}, f"Watermarked {len(results)} objects "
                              f"({', '.join(r.object_name for r in results)}); keys in "
                              f"{Path(results[0].key_path).parent}")
        return {"FINISHED"}

    def execute(self, context: bpy.types.Context) -> set[str]:
        if self.all_selected:
            return self._embed_selected(context)
        try:
            obj = _object(context, self.object_name, context.active_object)
            meshdata.check_mesh_object(obj)
            key_path = _setting(self, context, "key_path") or api.default_key_path(obj)
            with _Progress(context.window_manager) as progress:
                result = api.embed_object(obj, key_path=key_path, progress=progress,
                                          **self._options(context))
        except Exception as exc:  # noqa: BLE001 - every failure becomes a report
            return _report_failure(self, exc, "embed")
        settings = context.scene.meshmark
        settings.result_valid = False
        if not settings.key_path:
            settings.key_path = result.key_path
        self.report(
            {"INFO"},
            f"Watermarked '{result.object_name}' ({result.bits} bits, max move "
            f"{result.max_displacement:.3g}); key: {result.key_path}; "
            f"original: {result.original_path}",
        )
        return {"FINISHED"}


class MESHMARK_OT_verify(Operator):
    """Check whether the suspect mesh carries the watermark of the key"""

    bl_idname = "meshmark.verify"
    bl_label = "Verify Watermark"
    bl_options = {"REGISTER"}

    __annotations__ = {
        **verify_properties(),
        "key_path": embed_properties()["key_path"],
        "original_object_name": StringProperty(
            name="Original Object", default="",
            description="Name of the unwatermarked original object (overrides the "
                        "panel's original)",
        ),
        "suspect_object_name": StringProperty(
            name="Suspect", default="",
            description="Name of the object to check (empty: the panel's suspect, "
                        "else the active object)",
        ),
    }

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return context.scene is not None

    def execute(self, context: bpy.types.Context) -> set[str]:
        settings = context.scene.meshmark
        settings.result_valid = False
        try:
            suspect = _object(context, self.suspect_object_name,
                              settings.suspect_object or context.active_object)
            meshdata.check_mesh_object(suspect, "suspect object")
            original_object = None
            original_path = ""
            if self.original_object_name:
                original_object = _object(context, self.original_object_name, None)
            else:
                source = _setting(self, context, "original_source")
                if source == "OBJECT":
                    original_object = settings.original_object
                    if original_object is None:
                        raise meshdata.not_usable("Choose the original object")
                elif source == "FILE":
                    original_path = _setting(self, context, "original_path")
                    if not original_path:
                        raise meshdata.not_usable("Choose the original file")
            if original_object is not None and original_object == suspect:
                raise meshdata.not_usable("The original and the suspect are the same object")
            with _Progress(context.window_manager) as progress:
                res = api.verify_object(
                    suspect,
                    key_path=_setting(self, context, "key_path"),
                    original_object=original_object,
                    original_path=original_path,
                    threshold=(_setting(self, context, "threshold")
                               if _setting(self, context, "use_paper_threshold") else None),
                    max_false_positive=_setting(self, context, "max_false_positive"),
                    progress=progress,
                )
        except Exception as exc:  # noqa: BLE001 - every failure becomes a report
            return _report_failure(self, exc, "verify")
        store_result(settings, res, suspect.name)
        self.report({"INFO"} if res.present else {"WARNING"}, settings.result_summary)
        return {"FINISHED"}


def store_result(settings: bpy.types.PropertyGroup, res, suspect_name: str) -> None:
    """Copy a ``VerifyResult`` into the scene settings for the Verify panel."""
    settings.result_valid = True
    settings.result_present = bool(res.present)
    corr = float(res.correlation)
    settings.result_correlation = corr if math.isfinite(corr) else 0.0
    settings.result_bits = int(res.bits)
    settings.result_bit_errors = int(res.bit_errors)
    settings.result_fpp = format_probability(res.false_positive_probability)
    settings.result_message = res.message or ""
    verdict = "PRESENT" if res.present else "ABSENT"
    text = (f"Watermark {verdict} in '{suspect_name}': false-alarm probability "
            f"{format_probability(res.false_alarm_probability)} ({res.decision_rule}), "
            f"correlation {corr:.3f}, {int(res.bit_errors)}/{int(res.bits)} "
            f"bit errors, binomial false-positive probability {settings.result_fpp}")
    if res.message:
        text += f", message '{res.message}'"
    settings.result_summary = text


CLASSES = (MESHMARK_OT_embed, MESHMARK_OT_verify)


def register() -> None:
    """Register the operators."""
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister() -> None:
    """Unregister the operators."""
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
