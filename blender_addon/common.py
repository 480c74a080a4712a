"""What the add-on's modules share: the names left on objects, paths, the defaults.

``DEFAULTS`` is the core's ``defaults`` module, read by ``core_loader`` without importing
the core, so every keyword default and panel setting comes from the one source.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import bpy

from .core_loader import core_defaults

DEFAULTS = core_defaults()
ORIGINALS_COLLECTION = "meshmark originals"
#: Custom properties left on a watermarked object, read back by verification.
PROP_KEY = "meshmark_key"
PROP_ORIGINAL_FILE = "meshmark_original_file"
PROP_ORIGINAL_OBJECT = "meshmark_original_object"
#: The colour attribute the heat map writes (``heatmap.show_heat_map``).
HEAT_ATTRIBUTE = "meshmark_heat"

Progress = Callable[[int, int], None]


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


def key_file_of(obj: bpy.types.Object | None, key_path: str = "") -> str:
    """The key file to use for ``obj``: ``key_path`` when given, else the key recorded on
    the object at embedding ('' when neither)."""
    if key_path:
        return resolve_path(key_path)
    return str(obj.get(PROP_KEY, "")) if obj is not None else ""


def existing_mark(obj: bpy.types.Object | None) -> str:
    """A warning when ``obj`` already carries a meshmark key ('' otherwise)."""
    key = obj.get(PROP_KEY) if obj is not None else None
    if not key:
        return ""
    return (f"'{obj.name}' already carries a meshmark watermark (key {Path(str(key)).name}): "
            "embedding again adds a second watermark over the first")
