"""The operator ``meshmark.embed`` and what every operator shares (``operators_verify``
has verify, save report and the heat map).

Each does its whole job in ``execute()`` (``invoke()`` only asks for a confirmation or a
file name), so it runs the same from the N-panel, from ``bpy.ops.meshmark.embed(...)``
in a headless script, and from ``blender --background --python``. An argument passed to
the operator wins; an argument left unset is taken from the scene settings
(``scene.meshmark``) that the panels edit.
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
from .props import embed_properties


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
        use_budget = _setting(self, context, "use_max_mrms")
        return dict(
            seed=_setting(self, context, "seed"),
            bits=_setting(self, context, "bits"),
            message=_setting(self, context, "message") if use_message else None,
            strength=None if use_budget else _setting(self, context, "strength"),
            max_mrms=_setting(self, context, "max_mrms") if use_budget else None,
            patch_size=_setting(self, context, "patch_size"),
            band=_setting(self, context, "band"),
            scheme=_setting(self, context, "scheme"),
            tangential=_setting(self, context, "tangential"),
            keep_original_object=_setting(self, context, "keep_original_object"),
            overwrite=_setting(self, context, "overwrite"),
            scene=context.scene,
        )

    def _targets(self, context: bpy.types.Context) -> list[bpy.types.Object]:
        if self.all_selected:
            return [o for o in context.selected_objects if o.type == "MESH"]
        obj = _object(context, self.object_name, context.active_object)
        return [obj] if obj is not None else []

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        """From the UI: confirm first when a target already carries a meshmark key."""
        try:
            warning = "; ".join(filter(None, map(api.existing_mark, self._targets(context))))
        except Exception:  # noqa: BLE001 - execute() reports it
            warning = ""
        if warning:
            return context.window_manager.invoke_confirm(
                self, event, title="Already watermarked", message=warning,
                confirm_text="Embed Again", icon="WARNING")
        return self.execute(context)

    def _embed_selected(self, context: bpy.types.Context) -> set[str]:
        """``all_selected``: every selected mesh object, one key each (one undo step: one
        operator call)."""
        try:
            objects = self._targets(context)
            warnings = [w for w in map(api.existing_mark, objects) if w]
            key_path = _setting(self, context, "key_path")
            key_dir = self.key_dir or (str(Path(api.resolve_path(key_path)).parent)
                                       if key_path else ("//" if bpy.data.filepath else ""))
            with _Progress(context.window_manager) as progress:
                results = api.embed_objects(objects, key_dir=key_dir, progress=progress,
                                            **self._options(context))
        except Exception as exc:  # noqa: BLE001 - every failure becomes a report
            return _report_failure(self, exc, "embed")
        context.scene.meshmark.result_valid = False
        for warning in warnings:
            self.report({"WARNING"}, warning)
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
            warning = api.existing_mark(obj)  # before the key property is replaced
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
        if warning:
            self.report({"WARNING"}, warning)
        budget = "" if result.mrms is None else f", MRMS {result.mrms:.4g} %"
        self.report(
            {"INFO"},
            f"Watermarked '{result.object_name}' ({result.bits} bits, strength "
            f"{result.strength:.3g}{budget}, max move {result.max_displacement:.3g}); "
            f"key: {result.key_path}; original: {result.original_path}",
        )
        return {"FINISHED"}


CLASSES = (MESHMARK_OT_embed,)


# Blender's own helper: registers CLASSES in order, unregisters them in reverse
register, unregister = bpy.utils.register_classes_factory(CLASSES)
