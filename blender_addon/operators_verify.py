"""Operators ``meshmark.verify`` (one suspect, or every selected one), ``meshmark.save_report``
(verify and write the HTML report of ``meshmark verify --report``) and
``meshmark.heat_map`` (show or hide where the mark sits). Same rules as ``operators``:
the work is in ``execute()``; unset arguments come from ``scene.meshmark``."""

import math
from typing import Any

import bpy
from bpy.props import BoolProperty, StringProperty
from bpy.types import Operator

from . import api, meshdata
from .operators import _object, _Progress, _report_failure, _setting, format_probability
from .props import embed_properties, verify_properties


def _names() -> dict:
    """Fresh definitions of the object-name arguments of verify and save report."""
    return {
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


def _originals(op: Operator, context: bpy.types.Context) -> dict[str, Any]:
    """``original_object`` / ``original_path`` of the operator, else of the panel."""
    settings = context.scene.meshmark
    if op.original_object_name:
        return {"original_object": _object(context, op.original_object_name, None)}
    source = _setting(op, context, "original_source")
    if source == "OBJECT":
        if settings.original_object is None:
            raise meshdata.not_usable("Choose the original object")
        return {"original_object": settings.original_object}
    if source == "FILE":
        path = _setting(op, context, "original_path")
        if not path:
            raise meshdata.not_usable("Choose the original file")
        return {"original_path": path}
    return {}


def _verify_options(op: Operator, context: bpy.types.Context) -> dict[str, Any]:
    """The keyword arguments of ``api.verify_object`` shared by every suspect."""
    paper = _setting(op, context, "use_paper_threshold")
    return dict(key_path=_setting(op, context, "key_path"),
                threshold=_setting(op, context, "threshold") if paper else None,
                max_false_positive=_setting(op, context, "max_false_positive"),
                **_originals(op, context))


def _suspect(op: Operator, context: bpy.types.Context, options: dict) -> bpy.types.Object:
    suspect = _object(context, op.suspect_object_name,
                      context.scene.meshmark.suspect_object or context.active_object)
    meshdata.check_mesh_object(suspect, "suspect object", allow_modifiers=True)
    if options.get("original_object") is not None and options["original_object"] == suspect:
        raise meshdata.not_usable("The original and the suspect are the same object")
    return suspect


class MESHMARK_OT_verify(Operator):
    """Check whether the suspect mesh carries the watermark of the key"""

    bl_idname = "meshmark.verify"
    bl_label = "Verify Watermark"
    bl_options = {"REGISTER"}

    __annotations__ = {
        **verify_properties(),
        "key_path": embed_properties()["key_path"],
        **_names(),
        "all_selected": BoolProperty(
            name="All Selected", default=False,
            description="Verify every selected mesh object (but the original) against the "
                        "same original and key; one result row per object, and a failure "
                        "on one object is its row",
        ),
    }

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return context.scene is not None

    def execute(self, context: bpy.types.Context) -> set[str]:
        settings = context.scene.meshmark
        settings.result_valid = False
        settings.result_rows.clear()
        if self.all_selected:
            return self._verify_selected(context)
        try:
            options = _verify_options(self, context)
            suspect = _suspect(self, context, options)
            with _Progress(context.window_manager) as progress:
                res = api.verify_object(suspect, progress=progress, **options)
        except Exception as exc:  # noqa: BLE001 - every failure becomes a report
            return _report_failure(self, exc, "verify")
        store_result(settings, res, suspect.name)
        self.report({"INFO"} if res.present else {"WARNING"}, settings.result_summary)
        return {"FINISHED"}

    def _verify_selected(self, context: bpy.types.Context) -> set[str]:
        try:
            options = _verify_options(self, context)
            suspects = [o for o in context.selected_objects if o.type == "MESH"
                        and o != options.get("original_object")]
            if not suspects:
                raise meshdata.not_usable("Select the suspect mesh objects")
            with _Progress(context.window_manager) as progress:
                rows = api.verify_objects(suspects, progress=progress, **options)
        except Exception as exc:  # noqa: BLE001 - every failure becomes a report
            return _report_failure(self, exc, "verify")
        for text, state in store_rows(context.scene.meshmark, rows):
            self.report({"INFO"} if state == "PRESENT" else {"WARNING"}, text)
        counts = [sum(r.state == s for r in context.scene.meshmark.result_rows)
                  for s in ("PRESENT", "ABSENT", "FAILED")]
        self.report({"INFO"}, f"Verified {len(rows)} objects: {counts[0]} present, "
                              f"{counts[1]} absent, {counts[2]} failed")
        return {"FINISHED"}


class MESHMARK_OT_save_report(Operator):
    """Verify the suspect and save the self-contained HTML report (verdict in words,
    pictures, SHA-256 record), as meshmark verify --report does"""

    bl_idname = "meshmark.save_report"
    bl_label = "Save Report"
    bl_options = {"REGISTER"}

    __annotations__ = {
        **verify_properties(),
        "key_path": embed_properties()["key_path"],
        **_names(),
        "filepath": StringProperty(name="Report File", default="", subtype="FILE_PATH",
                                   description="HTML file to write"),
        "filter_glob": StringProperty(default="*.html", options={"HIDDEN"},
                                      description="Files shown in the file browser"),
        "check_existing": BoolProperty(default=True, options={"HIDDEN"},
                                       description="Warn in the file browser when the "
                                                   "file exists"),
        "overwrite": BoolProperty(name="Overwrite", default=False,
                                  description="Replace an existing report file"),
    }

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        """Ask for the file (the browser warns about an existing one)."""
        reason = api.report_unavailable()
        if reason:
            self.report({"ERROR"}, reason)
            return {"CANCELLED"}
        if not self.filepath:
            name = bpy.path.clean_name(getattr(context.active_object, "name", "suspect"))
            self.filepath = ("//" if bpy.data.filepath else "") + f"{name}.meshmark-report.html"
        self.overwrite = True  # chosen in the browser, which shows that it exists
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context: bpy.types.Context) -> set[str]:
        settings = context.scene.meshmark
        settings.result_valid = False
        settings.result_rows.clear()
        try:
            if not self.filepath:
                raise meshdata.not_usable("Choose the report file")
            options = _verify_options(self, context)
            suspect = _suspect(self, context, options)
            with _Progress(context.window_manager) as progress:
                res = api.verify_object(suspect, report_path=self.filepath,
                                        overwrite_report=self.overwrite, progress=progress,
                                        **options)
        except Exception as exc:  # noqa: BLE001 - every failure becomes a report
            return _report_failure(self, exc, "report")
        store_result(settings, res, suspect.name)
        self.report({"INFO"}, f"Report saved: {api.resolve_path(self.filepath)} "
                              f"({'present' if res.present else 'absent'})")
        return {"FINISHED"}


class MESHMARK_OT_heat_map(Operator):
    """Show (or hide) where the watermark moved the object, as a colour attribute"""

    bl_idname = "meshmark.heat_map"
    bl_label = "Heat Map"
    bl_options = {"REGISTER", "UNDO"}

    __annotations__ = {
        "object_name": StringProperty(
            name="Object", default="",
            description="The watermarked object (empty: the active object)"),
        "show": BoolProperty(
            name="Show", default=True,
            description="Write the heat map (off: remove it); the original is found as "
                        "for verification (beside the object's key)"),
    }

    def execute(self, context: bpy.types.Context) -> set[str]:
        try:
            obj = _object(context, self.object_name, context.active_object)
            meshdata.check_mesh_object(obj, allow_modifiers=True)
            if not self.show:
                api.hide_heat_map(obj)
                self.report({"INFO"}, f"Heat map removed from '{obj.name}'")
                return {"FINISHED"}
            heat = api.show_heat_map(obj, key_path=context.scene.meshmark.key_path
                                     if not obj.get(api.PROP_KEY) else "")
        except Exception as exc:  # noqa: BLE001 - every failure becomes a report
            return _report_failure(self, exc, "heat map")
        for area in getattr(context.screen, "areas", ()):  # show it in solid shading
            if area.type == "VIEW_3D" and area.spaces.active.shading.type == "SOLID":
                area.spaces.active.shading.color_type = "VERTEX"  # labelled "Attribute"
        self.report({"INFO"}, f"Heat map on '{obj.name}' (colour attribute {heat.attribute}): "
                              f"largest move {heat.max_percent:.3g} % of the diagonal")
        return {"FINISHED"}


def _summary(res: Any, suspect_name: str) -> str:
    corr = float(res.correlation)
    text = (f"Watermark {'PRESENT' if res.present else 'ABSENT'} in '{suspect_name}': "
            f"false-alarm probability {format_probability(res.false_alarm_probability)} "
            f"({res.decision_rule}), correlation {corr if math.isfinite(corr) else 0.0:.3f}, "
            f"{int(res.bit_errors)}/{int(res.bits)} bit errors, binomial false-positive "
            f"probability {format_probability(res.false_positive_probability)}")
    return text + (f", message '{res.message}'" if res.message else "")


def store_result(settings: bpy.types.PropertyGroup, res: Any, suspect_name: str) -> None:
    """Copy a ``VerifyResult`` into the scene settings for the Verify panel."""
    settings.result_valid = True
    settings.result_present = bool(res.present)
    corr = float(res.correlation)
    settings.result_correlation = corr if math.isfinite(corr) else 0.0
    settings.result_bits = int(res.bits)
    settings.result_bit_errors = int(res.bit_errors)
    settings.result_fpp = format_probability(res.false_positive_probability)
    settings.result_message = res.message or ""
    settings.result_summary = _summary(res, suspect_name)


def store_rows(settings: bpy.types.PropertyGroup, rows: list) -> list[tuple[str, str]]:
    """Copy ``verify_objects`` rows into ``settings.result_rows``; returns (text, state)."""
    settings.result_rows.clear()
    out = []
    for row in rows:
        item = settings.result_rows.add()
        item.object_name = row.object_name
        if row.result is None:
            item.state, item.text = "FAILED", f"'{row.object_name}': error: {row.error}"
            item.short = f"{row.object_name}: {row.error}"
        else:
            item.state = "PRESENT" if row.result.present else "ABSENT"
            item.text = _summary(row.result, row.object_name)
            item.short = (f"{row.object_name}: {item.state.lower()} (false alarm "
                          f"{format_probability(row.result.false_alarm_probability)})")
        out.append((item.text, item.state))
    return out


CLASSES = (MESHMARK_OT_verify, MESHMARK_OT_save_report, MESHMARK_OT_heat_map)


# Blender's own helper: registers CLASSES in order, unregisters them in reverse
register, unregister = bpy.utils.register_classes_factory(CLASSES)
