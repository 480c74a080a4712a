"""bpy mesh <-> numpy arrays. The only module that touches Blender mesh data.

Reading: vertex positions (``vertices.foreach_get("co")``, local coordinates) and the
loop triangles (``loop_triangles.foreach_get("vertices")``), so quads and n-gons are
seen as Blender triangulates them, without changing the mesh.
Writing: only vertex positions (``foreach_set("co")``), plus the same displacement on
every shape key, so polygons, UVs, vertex groups, materials and shape-key offsets stay
exactly as they were; the heat map's colour attribute is the one other write.
A suspect is read with its modifiers applied on the fly (``evaluated_arrays``).
"""

from __future__ import annotations

import bpy
import numpy as np

from .core_loader import core_module


def not_usable(message: str) -> Exception:
    """The error for an object that cannot be watermarked or verified as it is (the
    message says why and what to do): the core's ``InputError``, a ``MeshmarkError``,
    which the operators report as one line."""
    return core_module("errors").InputError(message)


def check_mesh_object(obj: bpy.types.Object | None, role: str = "object", *,
                      allow_modifiers: bool = False) -> bpy.types.Mesh:
    """Return ``obj.data`` if ``obj`` is a mesh object meshmark can work on, else raise.

    Refuses: no object, a non-mesh object, an object in Edit Mode (its mesh data is
    stale until Edit Mode is left), unapplied modifiers (the visible shape is not the
    mesh data; unless ``allow_modifiers``: a suspect is read evaluated, see
    :func:`evaluated_arrays`), and an empty mesh.
    """
    if obj is None:
        raise not_usable(f"No {role}: select a mesh object")
    if obj.type != "MESH":
        raise not_usable(f"'{obj.name}' is a {obj.type.lower()} object, not a mesh")
    if obj.mode == "EDIT" or (obj.data is not None and obj.data.is_editmode):
        raise not_usable(f"'{obj.name}' is in Edit Mode: switch to Object Mode first")
    if len(obj.modifiers) and not allow_modifiers:
        names = ", ".join(m.name for m in obj.modifiers)
        raise not_usable(
            f"'{obj.name}' has unapplied modifiers ({names}): apply or remove them first"
        )
    mesh = obj.data
    if len(mesh.vertices) == 0 or len(mesh.polygons) == 0:
        raise not_usable(f"'{obj.name}' has no faces")
    return mesh


def mesh_positions(mesh: bpy.types.Mesh) -> np.ndarray:
    """Vertex positions in local coordinates, (m, 3) float64 (from Blender's float32)."""
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    return co.astype(np.float64).reshape(-1, 3)


def mesh_triangles(mesh: bpy.types.Mesh) -> np.ndarray:
    """The mesh's loop triangles as vertex indices, (t, 3) int64."""
    mesh.calc_loop_triangles()
    tri = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int32)
    mesh.loop_triangles.foreach_get("vertices", tri)
    return tri.astype(np.int64).reshape(-1, 3)


def mesh_to_arrays(mesh: bpy.types.Mesh) -> tuple[np.ndarray, np.ndarray]:
    """``(V float64 (m,3), F int64 (t,3))`` of a Blender mesh, Blender's vertex order."""
    return mesh_positions(mesh), mesh_triangles(mesh)


def object_to_arrays(obj: bpy.types.Object, role: str = "object") -> tuple[np.ndarray, np.ndarray]:
    """Checked ``(V, F)`` of a mesh object, in its local coordinates."""
    return mesh_to_arrays(check_mesh_object(obj, role))


def evaluated_arrays(obj: bpy.types.Object, role: str = "object",
                     depsgraph: bpy.types.Depsgraph | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """``(V, F)`` of the object as its modifiers make it, local coordinates.

    Without modifiers: the mesh data itself (exact, :func:`mesh_to_arrays`). With them:
    the depsgraph's evaluated mesh (``evaluated_get``, then ``to_mesh``), at the rest
    pose of its shape keys (only the reference key shown while it is evaluated, then put
    back): the mark is in every shape key, and a pose would be a deformation to undo.
    """
    mesh = check_mesh_object(obj, role, allow_modifiers=True)
    if not len(obj.modifiers):
        return mesh_to_arrays(mesh)
    saved = None
    if mesh.shape_keys is not None:
        saved = (obj.show_only_shape_key, obj.active_shape_key_index)
        obj.show_only_shape_key, obj.active_shape_key_index = True, 0
    try:
        deps = depsgraph if depsgraph is not None else bpy.context.evaluated_depsgraph_get()
        evaluated = obj.evaluated_get(deps)
        data = evaluated.to_mesh()
        try:
            if len(data.vertices) == 0 or len(data.polygons) == 0:
                raise not_usable(f"'{obj.name}' has no faces once its modifiers are applied")
            return mesh_to_arrays(data)
        finally:
            evaluated.to_mesh_clear()
    finally:
        if saved is not None:
            obj.show_only_shape_key, obj.active_shape_key_index = saved


def set_point_colors(mesh: bpy.types.Mesh, name: str, rgba: np.ndarray) -> None:
    """Write (m, 4) linear RGBA as the float colour attribute ``name`` on the vertices
    (replacing one of that name) and make it the active colour, as the viewport's
    *Attribute* colour shows it."""
    rgba = np.asarray(rgba, dtype=np.float32).reshape(-1, 4)
    if len(rgba) != len(mesh.vertices):
        raise ValueError(f"expected {len(mesh.vertices)} colours, got {len(rgba)}")
    remove_attribute(mesh, name)
    attr = mesh.color_attributes.new(name=name, type="FLOAT_COLOR", domain="POINT")
    attr.data.foreach_set("color", rgba.ravel())
    mesh.color_attributes.active_color = attr
    mesh.update()


def remove_attribute(mesh: bpy.types.Mesh, name: str) -> bool:
    """Remove the colour attribute ``name``; False when there was none."""
    attr = mesh.color_attributes.get(name)
    if attr is None:
        return False
    mesh.color_attributes.remove(attr)
    mesh.update()
    return True


def set_positions(mesh: bpy.types.Mesh, V: np.ndarray) -> None:
    """Write new vertex positions (m, 3) back; shape keys get the same displacement.

    Adding the displacement to every key block keeps each shape key's offset from the
    basis unchanged, so the watermark is in every pose and no shape key is altered.
    """
    V = np.asarray(V, dtype=np.float64).reshape(-1, 3)
    if len(V) != len(mesh.vertices):
        raise ValueError(f"expected {len(mesh.vertices)} positions, got {len(V)}")
    old = mesh_positions(mesh)
    mesh.vertices.foreach_set("co", V.astype(np.float32).ravel())
    keys = mesh.shape_keys
    if keys is not None:
        delta = (V - old).astype(np.float64)
        buf = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
        for block in keys.key_blocks:
            block.data.foreach_get("co", buf)
            block.data.foreach_set(
                "co", (buf.astype(np.float64) + delta.ravel()).astype(np.float32)
            )
        # foreach_set tags nothing: without this the depsgraph keeps evaluating the old
        # shape keys, and the evaluated mesh (what verification reads) is stale
        keys.update_tag()
    mesh.update()


def new_mesh_object(name: str, V: np.ndarray, F: np.ndarray,
                    collection: bpy.types.Collection | None = None) -> bpy.types.Object:
    """Create a triangle-mesh object from arrays (used for originals read from files)."""
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(np.asarray(V, dtype=np.float64).tolist(), [],
                     np.asarray(F, dtype=np.int64).tolist())
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    (collection or bpy.context.scene.collection).objects.link(obj)
    return obj
