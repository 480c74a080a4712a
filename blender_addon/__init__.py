"""meshmark for Blender: embed and verify invisible ownership watermarks in meshes.

A Blender extension (``blender_manifest.toml``, no ``bl_info``). The Blender modules
are imported inside ``register()``, so the bpy-free helpers of this package
(``core_loader``, ``build``) import without Blender too; mesh files are read and
written by the core's own ``meshmark.formats``. The watermarking
itself is done by the ``meshmark`` core (bundled copy, else the installed package).
"""

from __future__ import annotations

_MODULES: list = []


def register() -> None:
    """Register settings, operators, panels and preferences (in that order)."""
    from . import operators, operators_verify, panels, preferences, props

    _MODULES[:] = [props, operators, operators_verify, panels, preferences]
    for module in _MODULES:
        module.register()


def unregister() -> None:
    """Unregister everything ``register()`` registered, in reverse order."""
    for module in reversed(_MODULES):
        module.unregister()
    _MODULES.clear()
