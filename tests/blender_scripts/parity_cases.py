"""Headless Blender scenarios of issues 14 and 15 (verify several suspects, Save Report, the
MRMS budget, the evaluated suspect, the existing-key warning, the heat map, the documented
arguments), one per process, like ``run_case.py`` (whose helpers they use).

    python tests/blender_scripts/parity_cases.py CASE OUTDIR [ARGS...]
"""

from __future__ import annotations

import hashlib
import inspect
import json
import sys
import traceback
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import bpy
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run_case import (  # noqa: E402
    StubLayout,
    call_op,
    fresh_scene,
    make_suzanne,
    positions,
    register_from_repo,
    run_cases,
    verdict,
)


def draw(panel_cls) -> list:
    log: list = []
    try:
        panel_cls.draw(SimpleNamespace(layout=StubLayout(log)), bpy.context)
    except Exception:  # noqa: BLE001 - recorded for the test
        return [["error", traceback.format_exc()]]
    return log


def plain_suzanne(name: str):
    """A subdivided Suzanne without shape keys (its evaluated mesh is its mesh data)."""
    bpy.ops.mesh.primitive_monkey_add()
    obj = bpy.context.active_object
    mod = obj.modifiers.new("Subdivision", "SUBSURF")
    mod.levels = 1
    bpy.ops.object.modifier_apply(modifier=mod.name)
    obj.name = name
    return obj


def marked_suzanne(out: Path, name: str = "Marked", seed: int = 3) -> tuple[Any, Path]:
    obj = plain_suzanne(name)
    key = out / f"{name}.key.json"
    r = call_op(bpy.ops.meshmark.embed, object_name=obj.name, key_path=str(key), seed=seed,
                patch_size=300, keep_original_object=False)
    assert r["error"] is None, r
    return obj, key


def copy_object(obj, name: str, noise: float = 0.0):
    dup = obj.copy()
    dup.data = obj.data.copy()
    dup.name = name
    for k in list(dup.keys()):
        del dup[k]
    bpy.context.scene.collection.objects.link(dup)
    if noise:
        V = positions(dup)
        V += np.random.default_rng(1).normal(0, noise, V.shape)
        dup.data.vertices.foreach_set("co", V.astype(np.float32).ravel())
        dup.data.update()
    return dup


def case_verify_selected(out: Path, args: list[str]) -> dict[str, Any]:
    """Verify All Selected: one row per mesh object; a failure is its row."""
    fresh_scene()
    register_from_repo()
    from blender_addon import panels

    marked, key = marked_suzanne(out)
    noisy = copy_object(marked, "Noisy", noise=1e-4)
    clean = plain_suzanne("Clean")
    faceless = bpy.data.objects.new("Faceless", bpy.data.meshes.new("Faceless"))
    faceless.data.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [])
    bpy.context.scene.collection.objects.link(faceless)
    bpy.ops.object.empty_add()
    empty = bpy.context.active_object
    chosen = (marked, noisy, clean, faceless, empty)
    for obj in bpy.data.objects:
        obj.select_set(obj in chosen)
    s = bpy.context.scene.meshmark
    s.key_path = str(key)
    res: dict[str, Any] = {"op": call_op(bpy.ops.meshmark.verify, all_selected=True)}
    res["rows"] = [{"object": r.object_name, "state": r.state, "text": r.text,
                    "short": r.short} for r in s.result_rows]
    res["single_valid"] = s.result_valid
    res["panel"] = draw(panels.MESHMARK_PT_verify)
    res["single"] = call_op(bpy.ops.meshmark.verify, suspect_object_name=marked.name)
    res["rows_after_single"] = len(s.result_rows)
    res["single_verdict"] = verdict(s)
    return res


def case_evaluated(out: Path, args: list[str]) -> dict[str, Any]:
    """The suspect is read with its modifiers applied (``evaluated_get``), not refused."""
    fresh_scene()
    register_from_repo()
    marked, key = marked_suzanne(out)
    original = marked.data.copy()  # the unmarked mesh, from the file beside the key
    from meshmark import formats

    loaded = formats.load_mesh(key.with_name(key.stem + ".original.obj"))
    original.vertices.foreach_set("co", loaded.V.astype(np.float32).ravel())
    unmarked = bpy.data.objects.new("Unmarked", original)
    bpy.context.scene.collection.objects.link(unmarked)
    s = bpy.context.scene.meshmark
    res: dict[str, Any] = {}
    res["plain"] = call_op(bpy.ops.meshmark.verify, suspect_object_name="Unmarked",
                           key_path=str(key))
    res["plain_verdict"] = verdict(s)
    # a modifier that snaps every vertex onto the marked object's nearest vertex: the
    # mesh data stays unmarked, the evaluated mesh carries the mark
    mod = unmarked.modifiers.new("Snap", "SHRINKWRAP")
    mod.target = marked
    mod.wrap_method = "NEAREST_VERTEX"
    res["snapped"] = call_op(bpy.ops.meshmark.verify, suspect_object_name="Unmarked",
                             key_path=str(key))
    res["snapped_verdict"] = verdict(s)
    res["data_unchanged"] = bool(np.allclose(positions(unmarked), loaded.V, atol=1e-6))
    sub = marked.modifiers.new("Subdivision", "SUBSURF")
    sub.levels = 1
    res["subsurf"] = call_op(bpy.ops.meshmark.verify, suspect_object_name=marked.name,
                             key_path=str(key))
    res["embed_with_modifier"] = call_op(bpy.ops.meshmark.embed, object_name=marked.name,
                                         key_path=str(out / "again.json"), overwrite=True)
    # shape keys in a smiling pose and a modifier: read at the rest pose, state put back
    posed = make_suzanne(subdivisions=1)
    posed_key = out / "posed.json"
    res["posed_embed"] = call_op(bpy.ops.meshmark.embed, object_name=posed.name,
                                 key_path=str(posed_key), patch_size=300)
    posed.modifiers.new("Sub0", "SUBSURF").levels = 0  # a modifier that changes nothing
    state = lambda: [posed.show_only_shape_key, posed.active_shape_key_index,  # noqa: E731
                     [k.value for k in posed.data.shape_keys.key_blocks]]
    res["posed_before"] = state()
    res["posed"] = call_op(bpy.ops.meshmark.verify, suspect_object_name=posed.name,
                           key_path=str(posed_key))
    res["posed_verdict"] = verdict(s)
    res["posed_after"] = state()
    return res


def case_report(out: Path, args: list[str]) -> dict[str, Any]:
    """Save Report writes the report of ``meshmark verify --report``; without jinja2 the
    button says so in one line."""
    fresh_scene()
    register_from_repo()
    marked, key = marked_suzanne(out)
    html = out / "report.html"
    res: dict[str, Any] = {"key_sha256": hashlib.sha256(key.read_bytes()).hexdigest()}
    res["save"] = call_op(bpy.ops.meshmark.save_report, filepath=str(html),
                          suspect_object_name=marked.name, key_path=str(key))
    res["verdict"] = verdict(bpy.context.scene.meshmark)
    res["html"] = html.read_text() if html.is_file() else ""
    res["again"] = call_op(bpy.ops.meshmark.save_report, filepath=str(html),
                           suspect_object_name=marked.name, key_path=str(key))
    res["overwrite"] = call_op(bpy.ops.meshmark.save_report, filepath=str(html),
                               suspect_object_name=marked.name, key_path=str(key),
                               overwrite=True)
    sys.modules["jinja2"] = None  # this Blender cannot import jinja2
    missing = out / "missing.html"
    res["unavailable"] = call_op(bpy.ops.meshmark.save_report, filepath=str(missing),
                                 suspect_object_name=marked.name, key_path=str(key))
    res["unavailable_wrote"] = missing.exists()
    return res


def case_budget(out: Path, args: list[str]) -> dict[str, Any]:
    """The panel shows the real default strength and offers the MRMS budget."""
    fresh_scene()
    register_from_repo()
    from blender_addon import api, panels, props
    from meshmark import formats
    from meshmark.report import mrms_percent

    s = bpy.context.scene.meshmark
    rna = props.MeshmarkSettings.bl_rna.properties
    res: dict[str, Any] = {
        "strength_default": rna["strength"].default, "strength_min": rna["strength"].hard_min,
        "strength_tooltip": rna["strength"].description,
        "max_mrms_default": rna["max_mrms"].default,
        "defaults": [api.DEFAULTS.DEFAULT_STRENGTH, api.DEFAULTS.SUGGESTED_MAX_MRMS],
    }
    obj = make_suzanne(subdivisions=1)
    s.use_max_mrms = True
    s.max_mrms = 0.01
    res["panel"] = draw(panels.MESHMARK_PT_embed)
    key = out / "budget.json"
    res["embed"] = call_op(bpy.ops.meshmark.embed, key_path=str(key), seed=2, patch_size=300)
    original = formats.load_mesh(api.original_path_for_key(key))
    res["mrms"] = mrms_percent(original.V, positions(obj), original.F)
    res["strength"] = json.loads(key.read_text())["strength"]
    obj2 = make_suzanne(subdivisions=1)
    s.use_max_mrms = False
    key2 = out / "default.json"
    res["embed_default"] = call_op(bpy.ops.meshmark.embed, object_name=obj2.name,
                                   key_path=str(key2), seed=2, patch_size=300)
    res["strength_default_key"] = json.loads(key2.read_text())["strength"]
    try:
        api.embed_object(make_suzanne(0), key_path=str(out / "both.json"), strength=0.001,
                         max_mrms=0.01)
        res["both"] = None
    except Exception as exc:  # noqa: BLE001 - recorded for the test
        res["both"] = f"{type(exc).__name__}: {exc}"
    return res


def case_existing(out: Path, args: list[str]) -> dict[str, Any]:
    """Marking an object that already carries a key: a warning in the panel, a confirm
    from the UI, a warning report from a script."""
    fresh_scene()
    register_from_repo()
    from blender_addon import operators, panels

    fresh = make_suzanne(subdivisions=1)
    res: dict[str, Any] = {"panel_fresh": draw(panels.MESHMARK_PT_embed)}

    def invoke(obj) -> tuple[Any, list]:
        calls: list = []
        fake = SimpleNamespace(all_selected=False, object_name="",
                               execute=lambda c: {"EXECUTED"})
        fake._targets = lambda c: operators.MESHMARK_OT_embed._targets(fake, c)
        wm = SimpleNamespace(invoke_confirm=lambda op, ev, **kw: calls.append(kw)
                             or {"RUNNING_MODAL"})
        ctx = SimpleNamespace(window_manager=wm, active_object=obj, selected_objects=[obj])
        return sorted(operators.MESHMARK_OT_embed.invoke(fake, ctx, None)), calls

    res["invoke_fresh"], res["confirm_fresh"] = invoke(fresh)
    marked, _ = marked_suzanne(out)
    bpy.context.view_layer.objects.active = marked
    res["panel_marked"] = draw(panels.MESHMARK_PT_embed)
    res["invoke_marked"], res["confirm_marked"] = invoke(marked)
    res["again"] = call_op(bpy.ops.meshmark.embed, object_name=marked.name,
                           key_path=str(out / "again.json"), patch_size=300)
    return res


def case_heat(out: Path, args: list[str]) -> dict[str, Any]:
    """The heat-map toggle writes the mark's displacement as a colour attribute."""
    fresh_scene()
    register_from_repo()
    from blender_addon import api, panels
    from meshmark import formats

    marked, key = marked_suzanne(out)
    V_before = positions(marked)
    res: dict[str, Any] = {"show": call_op(bpy.ops.meshmark.heat_map, object_name=marked.name)}
    attr = marked.data.color_attributes.get(api.HEAT_ATTRIBUTE)
    res["attribute"] = None if attr is None else [attr.data_type, attr.domain]
    res["active"] = (marked.data.color_attributes.active_color_name
                     == api.HEAT_ATTRIBUTE)
    if attr is not None:
        rgba = np.empty(len(marked.data.vertices) * 4, np.float32)
        attr.data.foreach_get("color", rgba)
        rgba = rgba.reshape(-1, 4)
        original = formats.load_mesh(api.original_path_for_key(key))
        disp = np.linalg.norm(V_before - original.V, axis=1)
        light = rgba[:, :3].sum(axis=1)
        rank = lambda x: np.argsort(np.argsort(x))  # noqa: E731
        res["rank_correlation"] = float(np.corrcoef(rank(disp), rank(light))[0, 1])
        res["colour_range"] = [float(light.min()), float(light.max())]
    res["positions_unchanged"] = bool(np.array_equal(positions(marked), V_before))
    screen = bpy.context.screen
    res["shading"] = [a.spaces.active.shading.color_type for a in getattr(screen, "areas", ())
                      if a.type == "VIEW_3D" and a.spaces.active.shading.type == "SOLID"]
    res["panel_shown"] = draw(panels.MESHMARK_PT_embed)
    res["hide"] = call_op(bpy.ops.meshmark.heat_map, object_name=marked.name, show=False)
    res["attribute_after_hide"] = (marked.data.color_attributes.get(api.HEAT_ATTRIBUTE)
                                   is not None)
    plain = make_suzanne(subdivisions=0)  # unmarked: the panel's key (Marked's) is no fit
    res["other_mesh"] = call_op(bpy.ops.meshmark.heat_map, object_name=plain.name)
    bpy.context.scene.meshmark.key_path = ""
    res["no_original"] = call_op(bpy.ops.meshmark.heat_map, object_name=plain.name)
    return res


def case_signatures(out: Path, args: list[str]) -> dict[str, Any]:
    """What docs/BLENDER.md must document: the API signatures and operator arguments."""
    register_from_repo()
    from blender_addon import api, operators, operators_verify

    def sig(fn) -> list[list[Any]]:
        return [[p.name, None if p.default is inspect.Parameter.empty else repr(p.default)]
                for p in inspect.signature(fn).parameters.values()]

    res: dict[str, Any] = {"api": {fn.__name__: sig(fn) for fn in (
        api.embed_object, api.embed_objects, api.verify_object, api.verify_objects,
        api.show_heat_map, api.hide_heat_map)}}
    res["operators"] = {}
    for cls in operators.CLASSES + operators_verify.CLASSES:
        module, _, name = cls.bl_idname.partition(".")
        rna = getattr(getattr(bpy.ops, module), name).get_rna_type()
        res["operators"][cls.bl_idname] = sorted(
            p.identifier for p in rna.properties
            if p.identifier != "rna_type" and not p.is_hidden)
    from blender_addon import props

    rna = props.MeshmarkSettings.bl_rna.properties
    res["settings_defaults"] = {k: rna[k].default for k in (
        "keep_original_object", "tangential", "overwrite", "use_max_mrms")}
    return res


def case_installed(out: Path, args: list[str]) -> dict[str, Any]:
    """Install the built zip into the (temporary) user repository, enable, run."""
    import addon_utils

    zip_path = args[0]
    res: dict[str, Any] = {}
    res["install"] = call_op(bpy.ops.extensions.package_install_files, filepath=zip_path,
                             repo="user_default", enable_on_install=True)
    module = "bl_ext.user_default.meshmark"
    res["enabled"] = module in bpy.context.preferences.addons
    res["loaded"] = addon_utils.check(module)[1]
    ext_dir = Path(bpy.utils.user_resource("EXTENSIONS"))
    res["extensions_dir"] = str(ext_dir)
    site = sorted(ext_dir.glob(".local/lib/python*/site-packages"))
    res["wheel_site"] = [str(p) for p in site]
    res["wheels_installed"] = sorted(p.name for s in site for p in s.iterdir()
                                     if p.is_dir() and not p.name.endswith("-info"))
    bpy.ops.mesh.primitive_monkey_add()
    obj = bpy.context.active_object
    V0 = positions(obj)
    key = out / "installed.key.json"
    res["embed"] = call_op(bpy.ops.meshmark.embed, key_path=str(key), patch_size=300)
    res["moved_max"] = float(np.abs(positions(obj) - V0).max())
    res["verify"] = call_op(bpy.ops.meshmark.verify, key_path=str(key))
    res["present"] = verdict(bpy.context.scene.meshmark)
    # the report and the heat map from the bundled core and its jinja2/matplotlib wheels
    report = out / "installed.html"
    res["report"] = call_op(bpy.ops.meshmark.save_report, filepath=str(report),
                            key_path=str(key))
    res["report_written"] = report.is_file() and "data:image/png" in report.read_text()
    res["heat"] = call_op(bpy.ops.meshmark.heat_map)
    import importlib

    loader = importlib.import_module(module + ".core_loader")
    res["core_source"] = loader.CORE_SOURCE
    res["core_file"] = loader.load_core().__file__
    res["addon_file"] = importlib.import_module(module).__file__
    # this environment has its own jinja2/matplotlib ahead on sys.path: import the bundled
    # ones on their own, as a Blender without them would
    import subprocess

    code = ("import sys; sys.path.insert(0, sys.argv[1]); import jinja2, matplotlib, PIL, "
            "kiwisolver, contourpy, markupsafe; matplotlib.use('Agg'); "
            "import matplotlib.pyplot; print(jinja2.__file__); print(matplotlib.__file__)")
    proc = subprocess.run([sys.executable, "-c", code, *res["wheel_site"][:1]],
                          capture_output=True, text=True, timeout=300)
    res["report_libraries"] = proc.stdout.split() if proc.returncode == 0 else [proc.stderr]
    return res


CASES = {name[5:]: fn for name, fn in globals().items() if name.startswith("case_")}


if __name__ == "__main__":
    sys.exit(run_cases(CASES))
