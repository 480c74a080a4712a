"""Headless Blender scenarios for tests/test_blender.py, one per process.

    python tests/blender_scripts/run_case.py CASE OUTDIR [ARGS...]

Runs with the ``bpy`` wheel (never inside the pytest process: bpy and pymeshlab must
not share a process). Registers the add-on from the repository (``blender_addon``,
core from the environment) unless the case installs the built zip. Writes the
observations to ``OUTDIR/result.json``; the pytest side makes the assertions.
"""

from __future__ import annotations

import json
import sys
import traceback
from pathlib import Path
from typing import Any

import bpy
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
MESHES = ROOT.parent / "shared" / "meshes"


def register_from_repo():
    """Import the add-on package from the repository and register it."""
    sys.path.insert(0, str(ROOT))
    import blender_addon

    blender_addon.register()
    return blender_addon


def fresh_scene() -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)


def make_suzanne(subdivisions: int = 1) -> bpy.types.Object:
    """Suzanne with a subdivision applied (all quads), UVs, a vertex group, a shape key,
    a material and a non-identity transform."""
    bpy.ops.mesh.primitive_monkey_add(calc_uvs=True)
    obj = bpy.context.active_object
    if subdivisions:
        mod = obj.modifiers.new("Subdivision", "SUBSURF")
        mod.levels = subdivisions
        bpy.ops.object.modifier_apply(modifier=mod.name)
    me = obj.data
    vg = obj.vertex_groups.new(name="half")
    vg.add([v.index for v in me.vertices if v.co.x > 0], 0.75, "REPLACE")
    obj.shape_key_add(name="Basis")
    smile = obj.shape_key_add(name="Smile")
    co = np.empty(len(me.vertices) * 3, np.float32)
    smile.data.foreach_get("co", co)
    co = co.reshape(-1, 3)
    co[:, 2] += 0.05 * np.sin(co[:, 0] * 3)
    smile.data.foreach_set("co", co.ravel())
    mat = bpy.data.materials.new("Skin")
    me.materials.append(mat)
    obj.location = (1.0, -2.0, 0.5)
    obj.rotation_euler = (0.3, 0.1, 1.2)
    obj.scale = (2.0, 2.0, 2.0)
    bpy.context.view_layer.update()
    return obj


def positions(obj: bpy.types.Object) -> np.ndarray:
    me = obj.data
    co = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", co)
    return co.astype(np.float64).reshape(-1, 3)


def snapshot(obj: bpy.types.Object) -> dict[str, np.ndarray]:
    """Everything but positions that embedding must leave untouched."""
    me = obj.data
    out: dict[str, np.ndarray] = {}
    for name, coll, attr, dtype, width in (
        ("loop_start", me.polygons, "loop_start", np.int32, 1),
        ("loop_total", me.polygons, "loop_total", np.int32, 1),
        ("material_index", me.polygons, "material_index", np.int32, 1),
        ("loop_vertex", me.loops, "vertex_index", np.int32, 1),
        ("edges", me.edges, "vertices", np.int32, 2),
    ):
        arr = np.empty(len(coll) * width, dtype)
        coll.foreach_get(attr, arr)
        out[name] = arr
    for uv in me.uv_layers:
        arr = np.empty(len(me.loops) * 2, np.float32)
        uv.data.foreach_get("uv", arr)
        out[f"uv:{uv.name}"] = arr
    groups = [(v.index, g.group, g.weight) for v in me.vertices for g in v.groups]
    out["vertex_groups"] = np.array(groups, dtype=np.float64).reshape(-1, 3)
    if me.shape_keys is not None:
        basis = me.shape_keys.reference_key
        b = np.empty(len(me.vertices) * 3, np.float32)
        basis.data.foreach_get("co", b)
        for kb in me.shape_keys.key_blocks:
            k = np.empty(len(me.vertices) * 3, np.float32)
            kb.data.foreach_get("co", k)
            out[f"shape_offset:{kb.name}"] = k.astype(np.float64) - b.astype(np.float64)
    out["matrix_world"] = np.array(obj.matrix_world, dtype=np.float64)
    out["materials"] = np.array([hash(m.name) if m else 0 for m in me.materials])
    return out


def compare_snapshots(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, bool]:
    """Per item: equal (shape-key offsets to float32 rounding, the rest exactly)."""
    result = {}
    for name in sorted(set(a) | set(b)):
        if name not in a or name not in b:
            result[name] = False
        elif name.startswith("shape_offset:"):
            result[name] = bool(np.allclose(a[name], b[name], atol=1e-5))
        else:
            result[name] = bool(np.array_equal(a[name], b[name]))
    return result


def call_op(op, **kwargs) -> dict[str, Any]:
    """Run an operator; return its result set, or the error text bpy raised."""
    try:
        return {"result": sorted(op(**kwargs)), "error": None}
    except RuntimeError as exc:
        return {"result": ["ERROR"], "error": str(exc)}


def verdict(settings) -> dict[str, Any]:
    return {
        "valid": settings.result_valid, "present": settings.result_present,
        "correlation": settings.result_correlation, "bits": settings.result_bits,
        "bit_errors": settings.result_bit_errors, "fpp": settings.result_fpp,
        "message": settings.result_message, "summary": settings.result_summary,
    }


def read_obj_vertices(path: Path) -> np.ndarray:
    rows = [line.split()[1:4] for line in open(path) if line.startswith("v ")]
    return np.array(rows, dtype=np.float64)


# ----------------------------------------------------------------------------- cases


def case_register(out: Path, args: list[str]) -> dict[str, Any]:
    addon = register_from_repo()
    from blender_addon import operators, operators_verify, panels, props

    settings_rna = props.MeshmarkSettings.bl_rna
    missing_tooltips = [p.identifier for p in settings_rna.properties
                        if p.identifier != "rna_type" and not p.description]
    for cls in operators.CLASSES + operators_verify.CLASSES + (props.MeshmarkResultRow,):
        if issubclass(cls, bpy.types.PropertyGroup):  # a property group: its properties
            missing_tooltips += [f"{cls.__name__}.{p.identifier}" for p in
                                 cls.bl_rna.properties
                                 if p.identifier != "rna_type" and not p.description]
            continue
        module, _, name = cls.bl_idname.partition(".")
        op_rna = getattr(getattr(bpy.ops, module), name).get_rna_type()
        missing_tooltips += [f"{cls.bl_idname}.{p.identifier}" for p in op_rna.properties
                             if p.identifier != "rna_type" and not p.description]
    info = {
        "has_embed": hasattr(bpy.types, "MESHMARK_OT_embed"),
        "has_verify": hasattr(bpy.types, "MESHMARK_OT_verify"),
        "embed_options": sorted(operators.MESHMARK_OT_embed.bl_options),
        "operators": [c.bl_idname for c in operators.CLASSES + operators_verify.CLASSES
                      if hasattr(bpy.types, c.__name__)],
        "scene_settings": hasattr(bpy.context.scene, "meshmark"),
        "panels": {c.bl_idname: [c.bl_space_type, c.bl_region_type, c.bl_category,
                                 getattr(c, "bl_parent_id", "")] for c in panels.CLASSES},
        "panels_registered": [hasattr(bpy.types, c.bl_idname) for c in panels.CLASSES],
        "missing_tooltips": missing_tooltips,
        "has_bl_info": hasattr(addon, "bl_info"),
    }
    addon.unregister()
    info["unregistered"] = not hasattr(bpy.types, "MESHMARK_OT_embed") and not hasattr(
        bpy.types.Scene, "meshmark")
    return info


def case_suzanne(out: Path, args: list[str]) -> dict[str, Any]:
    fresh_scene()
    register_from_repo()
    from blender_addon import api, operators

    calls = []
    original_call = operators._Progress.__call__

    def counting(self, done, total):
        calls.append((done, total))
        original_call(self, done, total)

    operators._Progress.__call__ = counting
    obj = make_suzanne(subdivisions=1)
    me = obj.data
    before = snapshot(obj)
    V0 = positions(obj)
    n_quads = sum(1 for p in me.polygons if p.loop_total == 4)
    key_path = out / "suzanne.key.json"
    r_embed = call_op(bpy.ops.meshmark.embed, key_path=str(key_path), seed=11, bits=32,
                      patch_size=300)
    V1 = positions(obj)
    after = snapshot(obj)
    original_file = api.original_path_for_key(key_path)
    kept_name = obj.get(api.PROP_ORIGINAL_OBJECT)
    kept = bpy.data.objects.get(kept_name) if kept_name else None
    settings = bpy.context.scene.meshmark
    r_verify = call_op(bpy.ops.meshmark.verify, suspect_object_name=obj.name,
                       key_path=str(key_path))
    present = verdict(settings)
    r_verify_orig = call_op(bpy.ops.meshmark.verify, suspect_object_name=kept.name,
                            key_path=str(key_path)) if kept else None
    absent = verdict(settings)
    bbox = float(np.linalg.norm(V0.max(0) - V0.min(0)))
    return {
        "n_vertices": len(V0), "n_quads": n_quads, "n_polygons": len(me.polygons),
        "embed": r_embed, "verify": r_verify, "verify_original": r_verify_orig,
        "moved_max": float(np.abs(V1 - V0).max()), "bbox_diagonal": bbox,
        "unchanged": compare_snapshots(before, after),
        "key_exists": key_path.is_file(), "original_file_exists": original_file.is_file(),
        "key_tangent": json.loads(key_path.read_text()).get("tangent")
        if key_path.is_file() else None,
        "original_file_matches": bool(original_file.is_file() and np.array_equal(
            read_obj_vertices(original_file), V0)),
        "kept_object": kept_name, "kept_hidden": bool(kept and kept.hide_viewport
                                                      and kept.hide_render),
        "kept_in_collection": bool(kept and any(
            c.name == api.ORIGINALS_COLLECTION for c in kept.users_collection)),
        "kept_matches": bool(kept is not None and np.array_equal(positions(kept), V0)),
        "present": present, "absent_on_original": absent,
        "progress_calls": len(calls), "progress_last": list(calls[-1]) if calls else None,
    }


def case_selected(out: Path, args: list[str]) -> dict[str, Any]:
    """meshmark.embed(all_selected=True): every selected mesh object, one key each, one
    undo step; all or nothing when one of them cannot be written."""
    fresh_scene()
    register_from_repo()
    from blender_addon import api

    a = make_suzanne(subdivisions=1)
    a.name = "Monkey A"
    b = make_suzanne(subdivisions=1)
    b.name = "Monkey B"
    b.location = (4.0, 0.0, 0.0)
    c = make_suzanne(subdivisions=0)
    c.name = "Unselected"
    bpy.ops.object.empty_add()  # a selected non-mesh object is left out
    empty = bpy.context.active_object
    for obj in bpy.data.objects:
        obj.select_set(obj in (a, b, empty))
    V0 = {o.name: positions(o) for o in (a, b, c)}
    res: dict[str, Any] = {}
    keys = {o.name: out / f"{bpy.path.clean_name(o.name)}.meshmark.json" for o in (a, b)}
    # all or nothing: a key that is in the way of the second object stops both
    keys["Monkey B"].write_text("{}")
    res["blocked"] = call_op(bpy.ops.meshmark.embed, all_selected=True, key_dir=str(out),
                             patch_size=300)
    res["blocked_wrote_a"] = keys["Monkey A"].exists()
    res["blocked_moved"] = float(max(np.abs(positions(o) - V0[o.name]).max() for o in (a, b)))
    keys["Monkey B"].unlink()

    res["push"] = sorted(bpy.ops.ed.undo_push(message="before meshmark"))
    res["embed"] = call_op(lambda **kw: bpy.ops.meshmark.embed("EXEC_DEFAULT", True, **kw),
                           all_selected=True, key_dir=str(out), patch_size=300, seed=5)
    res["keys"] = {n: k.is_file() for n, k in keys.items()}
    res["originals"] = {n: api.original_path_for_key(k).is_file() for n, k in keys.items()}
    res["seeds"] = {n: json.loads(k.read_text())["seed"] for n, k in keys.items()
                    if k.is_file()}
    res["moved"] = {n: float(np.abs(positions(bpy.data.objects[n]) - V0[n]).max())
                    for n in V0}
    res["verdicts"] = {}
    for n, k in keys.items():
        r = api.verify_object(bpy.data.objects[n], key_path=str(k))
        res["verdicts"][n] = {"present": bool(r.present), "rule": r.decision_rule}
    res["undo"] = call_op(bpy.ops.ed.undo)  # one step takes back both objects
    res["restored_max_diff"] = {n: float(np.abs(positions(bpy.data.objects[n]) - V0[n]).max())
                                for n in ("Monkey A", "Monkey B")}
    return res


def case_undo(out: Path, args: list[str]) -> dict[str, Any]:
    """Headless undo/redo of meshmark.embed.

    Facts (bpy 5.0.1): a script's ``bpy.ops`` call pushes no undo step unless it is
    called with the positional ``undo=True`` argument (``op('EXEC_DEFAULT', True,
    ...)``), and after ``read_factory_settings`` there is no earlier step to return
    to until one is pushed (``bpy.ops.ed.undo_push``). The UI does both by itself.
    """
    fresh_scene()
    register_from_repo()
    obj = make_suzanne(subdivisions=1)
    name = obj.name
    V0 = positions(obj)
    res: dict[str, Any] = {}
    res["push"] = sorted(bpy.ops.ed.undo_push(message="before meshmark"))
    res["embed"] = call_op(lambda **kw: bpy.ops.meshmark.embed("EXEC_DEFAULT", True, **kw),
                           key_path=str(out / "undo.key.json"), patch_size=300)
    V1 = positions(bpy.data.objects[name])
    res["moved"] = float(np.abs(V1 - V0).max())
    res["undo"] = call_op(bpy.ops.ed.undo)
    V2 = positions(bpy.data.objects[name])
    res["restored_max_diff"] = float(np.abs(V2 - V0).max())
    res["restored_has_key_prop"] = "meshmark_key" in bpy.data.objects[name]
    res["redo"] = call_op(bpy.ops.ed.redo)
    V3 = positions(bpy.data.objects[name])
    res["redone_max_diff"] = float(np.abs(V3 - V1).max())
    # Without undo=True the script's call leaves no step of its own: undo cannot run.
    fresh_scene()
    obj = make_suzanne(subdivisions=0)
    res["plain_call"] = call_op(bpy.ops.meshmark.embed, key_path=str(out / "plain.key.json"),
                                patch_size=300)
    res["undo_poll_after_plain_call"] = bool(bpy.ops.ed.undo.poll())
    return res


def case_message(out: Path, args: list[str]) -> dict[str, Any]:
    """The buttons' way: no operator arguments, everything from scene.meshmark."""
    fresh_scene()
    register_from_repo()
    obj = make_suzanne(subdivisions=1)
    s = bpy.context.scene.meshmark
    s.use_message = True
    s.message = "ACME Ltd"
    s.seed = 4
    s.patch_size = 300
    s.tangential = False
    s.key_path = str(out / "msg.key.json")
    s.keep_original_object = False
    res = {"embed": call_op(bpy.ops.meshmark.embed)}
    res["kept_collection"] = bpy.data.collections.get("meshmark originals") is not None
    res["verify"] = call_op(bpy.ops.meshmark.verify)
    res["verdict"] = verdict(s)
    key = json.loads((out / "msg.key.json").read_text())
    res["key_seed"] = key.get("seed")
    res["key_patch_size"] = key.get("patch_size")
    res["key_tangent"] = key.get("tangent")
    res["object_key_prop"] = obj.get("meshmark_key")
    return res


def case_cow(out: Path, args: list[str]) -> dict[str, Any]:
    """Import the shared cow, check vertex order, embed, verify, export for the CLI."""
    fresh_scene()
    register_from_repo()
    path = MESHES / "cow.obj"
    bpy.ops.wm.obj_import(filepath=str(path))
    obj = bpy.context.selected_objects[0]
    bpy.context.view_layer.objects.active = obj
    file_V = read_obj_vertices(path)
    V0 = positions(obj)
    res: dict[str, Any] = {
        "file_vertices": len(file_V), "blender_vertices": len(V0),
        "import_keeps_order": bool(V0.shape == file_V.shape
                                   and np.abs(V0 - file_V).max() < 1e-6),
        "import_rotation": list(obj.rotation_euler),
    }
    key = out / "cow.key.json"
    res["embed"] = call_op(bpy.ops.meshmark.embed, key_path=str(key), seed=5,
                           keep_original_object=False)
    res["moved_max"] = float(np.abs(positions(obj) - V0).max())
    res["verify"] = call_op(bpy.ops.meshmark.verify, key_path=str(key))
    res["present"] = verdict(bpy.context.scene.meshmark)
    # Export as an artist would (File > Export > OBJ, default axes, world space).
    bpy.ops.object.select_all(action="DESELECT")
    obj.select_set(True)
    exported = out / "cow_blender_wm.obj"
    res["export"] = sorted(bpy.ops.wm.obj_export(filepath=str(exported),
                                                 export_selected_objects=True))
    exp_V = read_obj_vertices(exported)
    res["export_same_count"] = len(exp_V) == len(V0)
    # Default axes undo the import's rotation: the file holds the local coordinates,
    # to the exporter's 6 decimals, in Blender's vertex order.
    res["export_order_max_diff"] = (float(np.abs(exp_V - positions(obj)).max())
                                    if len(exp_V) == len(V0) else None)
    res["original_file"] = str(out / "cow.key.original.obj")
    res["exported"] = str(exported)
    res["key"] = str(key)
    return res


def case_verify_file(out: Path, args: list[str]) -> dict[str, Any]:
    """Verify a suspect file (watermarked elsewhere) against an original file and object."""
    original, suspect, key = args[:3]
    fresh_scene()
    register_from_repo()
    settings = bpy.context.scene.meshmark
    bpy.ops.wm.obj_import(filepath=suspect)
    sus = bpy.context.selected_objects[0]
    sus.name = "suspect"
    res: dict[str, Any] = {}
    settings.original_source = "FILE"
    settings.original_path = original
    settings.suspect_object = sus
    settings.key_path = key
    res["file"] = call_op(bpy.ops.meshmark.verify)
    res["file_verdict"] = verdict(settings)
    bpy.ops.object.select_all(action="DESELECT")
    bpy.ops.wm.obj_import(filepath=original)
    orig = bpy.context.selected_objects[0]
    orig.name = "original"
    settings.original_source = "OBJECT"
    settings.original_object = orig
    res["object"] = call_op(bpy.ops.meshmark.verify)
    res["object_verdict"] = verdict(settings)
    # The unwatermarked original as the suspect: must be absent.
    res["negative"] = call_op(bpy.ops.meshmark.verify, suspect_object_name=orig.name,
                              original_source="FILE", original_path=original)
    res["negative_verdict"] = verdict(settings)
    return res


class StubLayout:
    """Records what a panel draws and checks it against RNA, like UILayout would."""

    _icons = None

    def __init__(self, log: list) -> None:
        self.log = log
        self.use_property_split = False
        self.use_property_decorate = True
        self.enabled = True
        self.active = True
        self.alert = False
        self.scale_y = 1.0

    @classmethod
    def icons(cls) -> set[str]:
        if cls._icons is None:
            fn = bpy.types.UILayout.bl_rna.functions["label"]
            cls._icons = {i.identifier for i in fn.parameters["icon"].enum_items}
        return cls._icons

    def _check_icon(self, icon: str) -> None:
        if icon not in self.icons():
            raise ValueError(f"unknown icon {icon!r}")

    def _child(self, kind: str) -> StubLayout:
        self.log.append((kind,))
        return StubLayout(self.log)

    def row(self, align: bool = False, heading: str = "") -> StubLayout:
        return self._child("row")

    def column(self, align: bool = False, heading: str = "") -> StubLayout:
        return self._child("column")

    def box(self) -> StubLayout:
        return self._child("box")

    def split(self, factor: float = 0.0, align: bool = False) -> StubLayout:
        return self._child("split")

    def separator(self, factor: float = 1.0) -> None:
        self.log.append(("separator",))

    def prop(self, data, prop: str, text: str | None = None, icon: str = "NONE",
             **kw: Any) -> None:
        if prop not in data.bl_rna.properties:
            raise AttributeError(f"{type(data).__name__} has no property {prop!r}")
        self._check_icon(icon)
        self.log.append(("prop", prop))

    def operator(self, idname: str, text: str | None = None, icon: str = "NONE", **kw: Any):
        module, _, name = idname.partition(".")
        if not hasattr(getattr(bpy.ops, module), name) or not hasattr(
                bpy.types, f"{module.upper()}_OT_{name}"):
            raise AttributeError(f"no operator {idname}")
        self._check_icon(icon)
        self.log.append(("operator", idname))
        return type("OperatorProps", (), {})()

    def label(self, text: str = "", icon: str = "NONE", **kw: Any) -> None:
        if not isinstance(text, str):
            raise TypeError("label text must be a str")
        self._check_icon(icon)
        self.log.append(("label", text))


def case_draw(out: Path, args: list[str]) -> dict[str, Any]:
    """Draw every panel in several UI states with a checking stub layout."""
    from types import SimpleNamespace

    fresh_scene()
    register_from_repo()
    from blender_addon import panels

    settings = bpy.context.scene.meshmark
    states: dict[str, Any] = {}

    def draw_all(state: str) -> None:
        drawn = {}
        for cls in panels.CLASSES:
            log: list = []
            try:
                cls.draw(SimpleNamespace(layout=StubLayout(log)), bpy.context)
                drawn[cls.bl_idname] = log
            except Exception:  # noqa: BLE001 - recorded for the test
                drawn[cls.bl_idname] = {"error": traceback.format_exc()}
        states[state] = drawn

    draw_all("no_object")
    bpy.ops.mesh.primitive_monkey_add()
    draw_all("mesh_active")
    settings.use_message = True
    settings.original_source = "OBJECT"
    draw_all("message_object_source")
    settings.original_source = "FILE"
    settings.result_valid = True
    settings.result_present = True
    settings.result_correlation = 0.97
    settings.result_bits = 32
    settings.result_bit_errors = 1
    settings.result_fpp = "1.2e-09"
    settings.result_message = "ACME"
    draw_all("with_result")
    settings.result_present = False
    draw_all("absent_result")
    first = bpy.context.active_object
    bpy.ops.mesh.primitive_monkey_add(location=(3.0, 0.0, 0.0))
    first.select_set(True)
    draw_all("two_selected")
    return states


def case_bad(out: Path, args: list[str]) -> dict[str, Any]:
    """Every refusal must be a clean report (RuntimeError from bpy.ops), no change."""
    fresh_scene()
    register_from_repo()
    from blender_addon import api

    res: dict[str, Any] = {}
    key = out / "bad.key.json"

    res["no_object"] = call_op(bpy.ops.meshmark.embed, key_path=str(key))

    bpy.ops.object.camera_add()
    res["camera"] = call_op(bpy.ops.meshmark.embed, key_path=str(key))

    bpy.ops.mesh.primitive_monkey_add()
    monkey = bpy.context.active_object
    monkey.modifiers.new("Subdivision", "SUBSURF")
    V0 = positions(monkey)
    res["modifier"] = call_op(bpy.ops.meshmark.embed, key_path=str(key))
    res["modifier_unchanged"] = bool(np.array_equal(positions(monkey), V0))
    monkey.modifiers.clear()

    bpy.ops.object.mode_set(mode="EDIT")
    res["edit_mode"] = call_op(bpy.ops.meshmark.embed, key_path=str(key))
    bpy.ops.object.mode_set(mode="OBJECT")

    bpy.ops.mesh.primitive_plane_add()
    plane = bpy.context.active_object
    res["too_small"] = call_op(bpy.ops.meshmark.embed, key_path=str(key), bits=32)
    res["too_small_no_key"] = not key.exists()

    bpy.context.view_layer.objects.active = monkey
    res["no_key_path"] = call_op(bpy.ops.meshmark.embed, key_path="")
    res["verify_missing_key"] = call_op(bpy.ops.meshmark.verify,
                                        key_path=str(out / "nope.json"))
    bad_key = out / "corrupt.key.json"
    bad_key.write_text("{not json")
    api.original_path_for_key(bad_key).write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    res["verify_corrupt_key"] = call_op(bpy.ops.meshmark.verify, key_path=str(bad_key))
    # A real key, verified against the wrong original (the plane): key/original mismatch.
    good = out / "good.key.json"
    res["embed_good"] = call_op(bpy.ops.meshmark.embed, key_path=str(good), patch_size=300)
    res["verify_wrong_original"] = call_op(
        bpy.ops.meshmark.verify, key_path=str(good), original_object_name=plane.name)
    res["plane_unchanged"] = plane.get(api.PROP_KEY) is None
    res["verify_missing_original_file"] = call_op(
        bpy.ops.meshmark.verify, key_path=str(good), original_source="FILE",
        original_path=str(out / "missing.obj"))
    V_good = positions(monkey)
    res["key_exists_again"] = call_op(bpy.ops.meshmark.embed, key_path=str(good))
    res["key_exists_unchanged"] = bool(np.array_equal(positions(monkey), V_good))
    return res


def run_cases(cases: dict[str, Any]) -> int:
    """Entry point of a case script: ``script CASE OUT [ARGS...]`` runs ``cases[CASE]``
    and writes its result dict to OUT/result.json (shared with parity_cases.py)."""
    case, out = sys.argv[1], Path(sys.argv[2])
    out.mkdir(parents=True, exist_ok=True)
    result = cases[case](out, sys.argv[3:])
    (out / "result.json").write_text(json.dumps(result, indent=1, default=str))
    return 0


CASES = {name[5:]: fn for name, fn in globals().items() if name.startswith("case_")}


if __name__ == "__main__":
    sys.exit(run_cases(CASES))
