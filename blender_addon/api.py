"""Python API of the add-on: watermark and verify Blender objects from scripts.

This is the thin layer between Blender and the meshmark core: it converts objects to
``(V, F)`` arrays (``meshdata``), calls the core (``meshmark.usecases.embed_and_save``,
``meshmark.verify``, ``meshmark.report``), and writes positions back. The operators and
panels call these functions; headless scripts may call them directly (docs/BLENDER.md)::

    from bl_ext.user_default.meshmark import api     # installed extension
    result = api.embed_object(obj, key_path="/tmp/suzanne.key.json", seed=7)
    results = api.embed_objects(bpy.context.selected_objects, key_dir="/tmp/keys")
    verdict = api.verify_object(suspect, key_path="/tmp/suzanne.key.json")
    rows = api.verify_objects(bpy.context.selected_objects, key_path="/tmp/k.json")

The functions live by role in ``embedding``, ``checking`` and ``heatmap``; this module
gathers them under one name.
"""

from __future__ import annotations

from .checking import VerifyRow, find_original, report_unavailable, verify_object, verify_objects
from .common import (
    DEFAULTS,
    HEAT_ATTRIBUTE,
    ORIGINALS_COLLECTION,
    PROP_KEY,
    PROP_ORIGINAL_FILE,
    PROP_ORIGINAL_OBJECT,
    Progress,
    default_key_path,
    existing_mark,
    key_file_of,
    original_path_for_key,
    resolve_path,
)
from .embedding import EmbedResult, embed_object, embed_objects
from .heatmap import HeatMap, has_heat_map, hide_heat_map, show_heat_map

__all__ = [
    "DEFAULTS", "HEAT_ATTRIBUTE", "ORIGINALS_COLLECTION", "PROP_KEY", "PROP_ORIGINAL_FILE",
    "PROP_ORIGINAL_OBJECT", "EmbedResult", "HeatMap", "Progress", "VerifyRow",
    "default_key_path", "embed_object", "embed_objects", "existing_mark", "find_original",
    "has_heat_map", "hide_heat_map", "key_file_of", "original_path_for_key",
    "report_unavailable", "resolve_path", "show_heat_map", "verify_object", "verify_objects",
]
