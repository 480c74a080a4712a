"""The heat map: where the watermark moved a marked object's surface, and how far, as a
colour attribute on the object (the report's heat map, ``meshmark.report``)."""

from __future__ import annotations

from dataclasses import dataclass

import bpy

from . import meshdata
from .checking import find_original
from .common import HEAT_ATTRIBUTE, key_file_of
from .core_loader import core_module


@dataclass
class HeatMap:
    """What ``show_heat_map`` wrote: the attribute and the largest displacement (mesh
    units, and % of the original's bounding-box diagonal)."""

    attribute: str
    max_displacement: float
    max_percent: float


def show_heat_map(obj: bpy.types.Object, *, key_path: str = "",
                  original_object: bpy.types.Object | None = None,
                  original_path: str = "") -> HeatMap:
    """Write the displacement of ``obj`` from its unwatermarked original as the point
    colour attribute ``meshmark_heat`` (made the active colour; dark = unmoved, bright =
    the 99.5th percentile and above, the report's "inferno" scale), positions untouched.

    The original is found as for verification (explicit object or file, else the
    ``.original.obj`` beside the key — ``key_path`` or the key recorded on ``obj`` —,
    else the hidden original object). ``obj`` must still have the original's vertices.
    """
    report = core_module("report")
    mesh = meshdata.check_mesh_object(obj, allow_modifiers=True)
    key_file = key_file_of(obj, key_path)
    if not (key_file or original_object or original_path):
        raise meshdata.not_usable(f"'{obj.name}' carries no meshmark key: set the key file "
                                  "(its original is saved beside it)")
    V_o, F_o, _ = find_original(obj, key_file, original_object=original_object,
                                original_path=original_path)
    V = meshdata.mesh_positions(mesh)
    if len(V) != len(V_o):
        raise meshdata.not_usable(
            f"'{obj.name}' has {len(V)} vertices, its original {len(V_o)}: the heat map "
            "needs the marked mesh itself")
    disp = report.vertex_displacement(V_o, V)
    meshdata.set_point_colors(mesh, HEAT_ATTRIBUTE,
                              report.heat_colors(V_o, F_o, disp, linear=True))
    mesh_mod = core_module("mesh")
    diagonal = mesh_mod.bbox_diagonal(V_o, mesh_mod.referenced_mask(F_o, len(V_o)))
    top = float(disp.max()) if len(disp) else 0.0
    return HeatMap(HEAT_ATTRIBUTE, top, 100.0 * top / diagonal if diagonal > 0 else 0.0)


def hide_heat_map(obj: bpy.types.Object) -> bool:
    """Remove the heat-map attribute from ``obj``; False when it had none."""
    return meshdata.remove_attribute(meshdata.check_mesh_object(obj, allow_modifiers=True),
                                     HEAT_ATTRIBUTE)


def has_heat_map(obj: bpy.types.Object | None) -> bool:
    """Whether ``obj`` shows the heat map (carries its colour attribute)."""
    return (obj is not None and obj.type == "MESH" and obj.data is not None
            and obj.data.color_attributes.get(HEAT_ATTRIBUTE) is not None)
