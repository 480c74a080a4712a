"""N-sidebar tab "Watermark" in the 3D viewport: Embed and Verify panels."""

import bpy
from bpy.types import Panel

from . import api

CATEGORY = "Watermark"
ROW_ICONS = {"PRESENT": "CHECKMARK", "ABSENT": "CANCEL", "FAILED": "ERROR"}


class _WatermarkPanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = CATEGORY


class MESHMARK_PT_embed(_WatermarkPanel, Panel):
    """Settings and button for embedding a watermark into the active mesh."""

    bl_idname = "MESHMARK_PT_embed"
    bl_label = "Embed"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        settings = context.scene.meshmark
        obj = context.active_object

        col = layout.column()
        col.prop(settings, "use_message")
        if settings.use_message:
            col.prop(settings, "message")
        else:
            col.prop(settings, "bits")
        col.prop(settings, "seed")
        col.prop(settings, "use_max_mrms")
        sub = col.column()
        sub.enabled = not settings.use_max_mrms
        sub.prop(settings, "strength")
        if settings.use_max_mrms:
            col.prop(settings, "max_mrms")
        col.prop(settings, "patch_size")
        col.prop(settings, "key_path")
        col.prop(settings, "overwrite")
        col.prop(settings, "keep_original_object")

        row = layout.row()
        row.scale_y = 1.4
        row.enabled = obj is not None and obj.type == "MESH"
        row.operator("meshmark.embed", icon="LOCKED")
        selected = [o for o in context.selected_objects if o.type == "MESH"]
        if len(selected) > 1:  # one key each, next to the key file (or the .blend file)
            op = layout.operator("meshmark.embed", icon="LOCKED",
                                 text=f"Embed All {len(selected)} Selected")
            op.all_selected = True
        if obj is None or obj.type != "MESH":
            layout.label(text="Select a mesh object", icon="INFO")
            return
        warning = api.existing_mark(obj)
        if warning:
            box = layout.box()
            box.alert = True
            box.label(text="Already watermarked: embedding again", icon="ERROR")
            box.label(text="adds a second watermark over the first")
            shown = api.has_heat_map(obj)  # a toggle: pressed while the map is shown
            op = layout.operator("meshmark.heat_map", text="Heat Map", icon="COLOR",
                                 depress=shown)
            op.show = not shown


class MESHMARK_PT_embed_advanced(_WatermarkPanel, Panel):
    """Band and scheme (sub-panel of Embed, closed by default)."""

    bl_idname = "MESHMARK_PT_embed_advanced"
    bl_label = "Advanced"
    bl_parent_id = "MESHMARK_PT_embed"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        settings = context.scene.meshmark
        layout.prop(settings, "band")
        layout.prop(settings, "scheme")
        row = layout.row()
        row.enabled = settings.scheme == "meshmark"
        row.prop(settings, "tangential")


class MESHMARK_PT_verify(_WatermarkPanel, Panel):
    """Original, suspect, key, button and the last verdict."""

    bl_idname = "MESHMARK_PT_verify"
    bl_label = "Verify"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        settings = context.scene.meshmark

        col = layout.column()
        col.prop(settings, "original_source")
        if settings.original_source == "OBJECT":
            col.prop(settings, "original_object")
        elif settings.original_source == "FILE":
            col.prop(settings, "original_path")
        col.prop(settings, "suspect_object")
        col.prop(settings, "key_path")
        col.prop(settings, "max_false_positive")
        col.prop(settings, "use_paper_threshold")
        if settings.use_paper_threshold:
            col.prop(settings, "threshold")

        row = layout.row()
        row.scale_y = 1.4
        row.operator("meshmark.verify", icon="VIEWZOOM")
        selected = [o for o in context.selected_objects if o.type == "MESH"]
        if len(selected) > 1:
            op = layout.operator("meshmark.verify", icon="VIEWZOOM",
                                 text=f"Verify All {len(selected)} Selected")
            op.all_selected = True
        layout.operator("meshmark.save_report", icon="FILE_TEXT", text="Save Report…")

        if len(settings.result_rows):
            box = layout.box()
            for item in settings.result_rows:
                box.label(text=item.short, icon=ROW_ICONS[item.state])
        if not settings.result_valid:
            return
        box = layout.box()
        if settings.result_present:
            box.label(text="Watermark present", icon="CHECKMARK")
        else:
            box.label(text="Watermark absent", icon="CANCEL")
        grid = box.column(align=True)
        grid.label(text=f"Correlation: {settings.result_correlation:.3f}")
        grid.label(text=f"Bit errors: {settings.result_bit_errors} / {settings.result_bits}")
        grid.label(text=f"False-positive probability: {settings.result_fpp}")
        if settings.result_message:
            grid.label(text=f"Message: {settings.result_message}")


CLASSES = (MESHMARK_PT_embed, MESHMARK_PT_embed_advanced, MESHMARK_PT_verify)


# Blender's own helper: registers CLASSES in order, unregisters them in reverse
register, unregister = bpy.utils.register_classes_factory(CLASSES)
