"""Add-on preferences: shows which meshmark core is in use (bundled or environment)."""

import bpy
from bpy.types import AddonPreferences

from . import core_loader


class MeshmarkPreferences(AddonPreferences):
    """Diagnostics for the add-on (its id is the extension's package name)."""

    bl_idname = __package__

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        try:
            core = core_loader.load_core()
        except core_loader.CoreUnavailableError as exc:
            layout.label(text=str(exc), icon="ERROR")
            return
        layout.label(text=f"meshmark core: {core_loader.CORE_SOURCE} ({core.__name__})")


CLASSES = (MeshmarkPreferences,)


# Blender's own helper: registers CLASSES in order, unregisters them in reverse
register, unregister = bpy.utils.register_classes_factory(CLASSES)
