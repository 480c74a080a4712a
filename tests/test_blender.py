"""The Blender add-on (issue 5), tested headless through the bpy wheel.

bpy and pymeshlab must never share a process, so every test that needs bpy runs
``tests/blender_scripts/run_case.py CASE`` in a subprocess and asserts on the JSON it
writes; the interop tests call the ``meshmark`` command in yet another process. The
bpy-free parts of the add-on (its mesh file I/O and the build script) are tested here
directly.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
MESHES = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"
SCRIPT = ROOT / "tests" / "blender_scripts" / "run_case.py"
PARITY = ROOT / "tests" / "blender_scripts" / "parity_cases.py"
sys.path.insert(0, str(ROOT))

from blender_addon import build  # noqa: E402
from meshmark import formats  # noqa: E402
from meshmark.errors import MeshError  # noqa: E402

HAS_BPY = subprocess.run([sys.executable, "-c", "import importlib.util as u; "
                          "raise SystemExit(u.find_spec('bpy') is None)"]).returncode == 0
needs_bpy = pytest.mark.skipif(not HAS_BPY, reason="the bpy wheel is not installed")


def run_case(case: str, out: Path, *args: str, env: dict[str, str] | None = None,
             timeout: int = 600, script: Path = SCRIPT) -> dict[str, Any]:
    """Run one headless Blender scenario in its own process; return its result JSON."""
    proc = subprocess.run([sys.executable, str(script), case, str(out), *args],
                          capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})
    assert proc.returncode == 0, f"{case} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    result = json.loads((out / "result.json").read_text())
    result["_stdout"], result["_stderr"] = proc.stdout, proc.stderr
    return result


def meshmark_cli(*args: str, timeout: int = 600) -> subprocess.CompletedProcess[str]:
    """The ``meshmark`` command of this environment (falls back to ``-m``)."""
    exe = Path(sys.executable).with_name("meshmark")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "meshlab_filters.cli"]
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=timeout)


def shared_mesh(name: str) -> Path:
    path = MESHES / name
    if not path.exists():
        pytest.skip(f"shared mesh {path} is not available")
    return path


# ----------------------------------------------------------------- bpy-free parts


def test_obj_writer_round_trips_float64_and_vertex_order_exactly(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    V = rng.standard_normal((50, 3)) * 1e3
    F = rng.integers(0, 40, (30, 3))  # vertices 40..49 stay unreferenced
    path = formats.save_mesh(V, F, tmp_path / "m.obj")  # the add-on's original file
    mesh = formats.load_mesh(path)
    V2, F2 = mesh.V, mesh.F
    assert np.array_equal(V2, V)
    assert np.array_equal(F2, F)
    assert not list(tmp_path.glob(".*tmp")), "atomic write left a temp file"


def test_reader_reads_off_and_ply_in_file_order_and_fans_polygons(tmp_path: Path) -> None:
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 1.0]])
    quads_tris = "4 0 1 2 3\n3 0 1 4\n"
    (tmp_path / "m.off").write_text("OFF\n5 2 0\n" + "".join(
        " ".join(map(str, v)) + "\n" for v in V) + quads_tris)
    header = ("ply\nformat {fmt} 1.0\nelement vertex 5\nproperty double x\nproperty double y\n"
              "property double z\nelement face 2\nproperty list uchar int vertex_indices\n"
              "end_header\n")
    (tmp_path / "a.ply").write_text(header.format(fmt="ascii") + "".join(
        " ".join(map(str, v)) + "\n" for v in V) + quads_tris)
    body = V.astype("<f8").tobytes()
    for face in ([0, 1, 2, 3], [0, 1, 4]):
        body += np.uint8(len(face)).tobytes() + np.asarray(face, "<i4").tobytes()
    (tmp_path / "b.ply").write_bytes(header.format(fmt="binary_little_endian").encode() + body)
    expected_F = np.array([[0, 1, 2], [0, 2, 3], [0, 1, 4]])
    for name in ("m.off", "a.ply", "b.ply"):
        mesh = formats.load_mesh(tmp_path / name)
        V2, F2 = mesh.V, mesh.F
        assert np.array_equal(V2, V), name
        assert np.array_equal(F2, expected_F), name


def test_reader_rejects_missing_and_unknown_files_with_one_sentence(tmp_path: Path) -> None:
    with pytest.raises(MeshError, match="does not exist"):
        formats.load_mesh(tmp_path / "nope.obj")
    (tmp_path / "x.fbx").write_text("x")
    with pytest.raises(MeshError, match="unknown mesh format"):
        formats.load_mesh(tmp_path / "x.fbx")


def test_build_makes_absolute_core_imports_relative() -> None:
    src = "from meshmark.errors import MeshError\n    from meshmark import key\nimport numpy\n"
    out = build.relativize_core_source(src, depth=0)
    assert "from .errors import MeshError" in out
    assert "    from . import key" in out
    assert "meshmark" not in out
    assert "from ..errors import" in build.relativize_core_source(src, depth=1)


def test_build_refuses_a_core_that_imports_a_front_end_or_itself_absolutely() -> None:
    with pytest.raises(build.BuildError, match="bpy or pymeshlab"):
        build.relativize_core_source("import pymeshlab\n", 0)
    with pytest.raises(build.BuildError, match="cannot be bundled"):
        build.relativize_core_source("import meshmark.errors\n", 0)


def test_bundled_core_copy_imports_as_a_subpackage(tmp_path: Path) -> None:
    pkg = tmp_path / "ext"
    (pkg / "vendor").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "vendor" / "__init__.py").write_text("")
    build.copy_core(pkg / "vendor" / "meshmark")
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import importlib; "
            "m = importlib.import_module('ext.vendor.meshmark'); "
            "import ext.vendor.meshmark.formats, ext.vendor.meshmark.usecases; "
            "import ext.vendor.meshmark.alignment.registration; "
            "assert m.__file__.startswith(sys.argv[1]), m.__file__; "
            "assert m.embed and m.verify and m.Key; "
            "import importlib.util as u; "
            "import ext.vendor.meshmark.report as r, ext.vendor.meshmark.evaluation.msdm2; "
            "assert u.find_spec('ext.vendor.meshmark.registry') is None; "
            "from pathlib import Path; "
            "assert (Path(r.__file__).parent / 'templates' / 'report.html.j2').is_file()")
    proc = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True,
                          text=True, cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_staged_manifest_lists_platforms_and_wheels_but_never_numpy(tmp_path: Path) -> None:
    wheels = []
    for name in ("scipy-1.17.1-cp311-cp311-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl",
                 "pymetis-2025.2.2-cp311-cp311-macosx_11_0_arm64.whl"):
        (tmp_path / name).write_bytes(b"")
        wheels.append(tmp_path / name)
    sets = [build.WheelSet("linux-x64", wheels[:1], []),
            build.WheelSet("macos-arm64", wheels[1:], [])]
    src = build.stage(tmp_path / "stage", sets)
    import tomllib

    manifest = tomllib.loads((src / "blender_manifest.toml").read_text())
    assert manifest["platforms"] == ["linux-x64", "macos-arm64"]
    assert manifest["wheels"] == [f"./wheels/{w.name}" for w in wheels]
    import re

    assert not re.search(r"^bl_info\s*=", (src / "__init__.py").read_text(), re.M)
    assert not any("numpy" in w for w in manifest["wheels"])
    assert (src / "vendor" / "meshmark" / "__init__.py").is_file()
    assert not (src / "build.py").exists()


def test_bundled_wheels_carry_every_runtime_dependency_but_numpy() -> None:
    """Blender installs wheels without resolving dependencies: the pinned set must be
    closed under the packages' own requirements (read from this environment)."""
    from importlib import metadata

    from packaging.requirements import Requirement

    pinned = {build._normalized(n) for n in build.PINNED}
    assert {"jinja2", "markupsafe", "matplotlib", "pillow"} <= pinned
    for name in build.PINNED:
        try:
            requires = metadata.requires(name) or []
        except metadata.PackageNotFoundError:
            pytest.skip(f"{name} is not installed here")
        for text in requires:
            req = Requirement(text)
            if req.marker is None or any(req.marker.evaluate({"extra": "", "python_version": v})
                                         for v in ("3.11", "3.13")):
                assert build._normalized(req.name) in pinned | {"numpy"}, (name, text)


def test_wheel_names_match_their_python_and_pure_wheels_serve_all() -> None:
    m = build._wheel_matches
    assert m("jinja2-3.1.6-py3-none-any.whl", "jinja2", "3.1.6", "3.13")
    assert m("python_dateutil-4.0.0-py2.py3-none-any.whl", "python-dateutil", "4.0.0", "3.11")
    assert m("scipy-1.17.1-cp311-cp311-win_amd64.whl", "scipy", "1.17.1", "3.11")
    assert not m("scipy-1.17.1-cp313-cp313-win_amd64.whl", "scipy", "1.17.1", "3.11")
    assert not m("scipy-1.17.0-cp311-cp311-win_amd64.whl", "scipy", "1.17.1", "3.11")
    assert build.LEFT_OUT == ("registry",) and "operators_verify.py" in build.ADDON_FILES


# ------------------------------------------------------------------- headless bpy


@pytest.fixture(scope="module")
def suzanne(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return run_case("suzanne", tmp_path_factory.mktemp("suzanne"))


@pytest.fixture(scope="module")
def registered(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return run_case("register", tmp_path_factory.mktemp("register"))


@pytest.fixture(scope="module")
def undo(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return run_case("undo", tmp_path_factory.mktemp("undo"))


@pytest.fixture(scope="module")
def bad(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return run_case("bad", tmp_path_factory.mktemp("bad"))


@needs_bpy
def test_addon_registers_operators_panels_and_scene_settings(registered) -> None:
    r = registered
    assert r["has_embed"] and r["has_verify"] and r["scene_settings"]
    assert r["embed_options"] == ["REGISTER", "UNDO"]
    assert r["operators"] == ["meshmark.embed", "meshmark.verify", "meshmark.save_report",
                              "meshmark.heat_map"]
    assert all(r["panels_registered"])
    for idname, (space, region, category, _parent) in r["panels"].items():
        assert (space, region, category) == ("VIEW_3D", "UI", "Watermark"), idname
    assert r["panels"]["MESHMARK_PT_embed_advanced"][3] == "MESHMARK_PT_embed"
    assert not r["has_bl_info"]
    assert r["unregistered"]


@needs_bpy
def test_every_setting_and_operator_property_has_a_tooltip(registered) -> None:
    assert registered["missing_tooltips"] == []


@needs_bpy
def test_embed_on_subdivided_suzanne_changes_only_vertex_positions(suzanne) -> None:
    assert suzanne["embed"]["error"] is None
    assert suzanne["n_quads"] == suzanne["n_polygons"] > 1000  # all quads after subdivision
    assert 0 < suzanne["moved_max"] < 0.01 * suzanne["bbox_diagonal"]
    unchanged = suzanne["unchanged"]
    assert {"uv:UVMap", "vertex_groups", "shape_offset:Smile", "loop_vertex",
            "loop_total", "materials", "matrix_world"} <= set(unchanged)
    assert all(unchanged.values()), unchanged


@needs_bpy
def test_embed_keeps_the_original_as_file_and_hidden_object(suzanne) -> None:
    assert suzanne["key_exists"] and suzanne["original_file_exists"]
    assert suzanne["key_tangent"] > 0  # the tangential part is on by default
    assert suzanne["original_file_matches"]
    assert suzanne["kept_object"] and suzanne["kept_hidden"] and suzanne["kept_in_collection"]
    assert suzanne["kept_matches"]


@needs_bpy
def test_watermarked_suzanne_verifies_present_and_its_original_absent(suzanne) -> None:
    p = suzanne["present"]
    assert p["valid"] and p["present"] and p["correlation"] >= 0.8
    assert p["bits"] == 32 and p["bit_errors"] == 0 and float(p["fpp"]) < 1e-6
    a = suzanne["absent_on_original"]
    assert a["valid"] and not a["present"] and a["correlation"] < 0.8


@needs_bpy
def test_embed_reports_progress_over_the_submeshes(suzanne) -> None:
    assert suzanne["progress_calls"] > 1
    done, total = suzanne["progress_last"]
    assert done == total > 1


@needs_bpy
def test_buttons_use_scene_settings_and_the_message_is_decoded(tmp_path: Path) -> None:
    r = run_case("message", tmp_path)
    assert r["embed"]["error"] is None and r["verify"]["error"] is None
    assert r["key_seed"] == 4 and r["key_patch_size"] == 300
    assert r["key_tangent"] == 0.0  # "Tangential Part" switched off in the panel
    assert not r["kept_collection"]
    assert r["object_key_prop"] == str(tmp_path / "msg.key.json")
    v = r["verdict"]
    assert v["present"] and v["message"] == "ACME Ltd" and v["bit_errors"] == 0


@needs_bpy
def test_undo_after_embed_restores_original_positions_headless(undo) -> None:
    r = undo
    assert r["embed"]["error"] is None and r["moved"] > 0
    assert r["undo"]["error"] is None
    assert r["restored_max_diff"] == 0.0
    assert not r["restored_has_key_prop"]
    assert r["redo"]["error"] is None and r["redone_max_diff"] == 0.0


@needs_bpy
def test_embed_all_selected_one_key_each_one_undo_step_all_or_nothing(tmp_path: Path) -> None:
    r = run_case("selected", tmp_path)
    # a key in the way of the second object: nothing written, nothing moved
    assert r["blocked"]["error"] and "already exists" in r["blocked"]["error"]
    assert not r["blocked_wrote_a"] and r["blocked_moved"] == 0.0
    assert r["embed"]["error"] is None, r["embed"]
    assert r["keys"] == {"Monkey A": True, "Monkey B": True}
    assert r["originals"] == {"Monkey A": True, "Monkey B": True}
    assert r["seeds"] == {"Monkey A": 5, "Monkey B": 6}  # another watermark each
    assert r["moved"]["Monkey A"] > 0 and r["moved"]["Monkey B"] > 0
    assert r["moved"]["Unselected"] == 0.0
    assert all(v["present"] for v in r["verdicts"].values()), r["verdicts"]
    assert r["undo"]["error"] is None
    assert r["restored_max_diff"] == {"Monkey A": 0.0, "Monkey B": 0.0}


@needs_bpy
def test_script_operator_call_without_undo_argument_leaves_no_undo_step(undo) -> None:
    # Documents the bpy behaviour that docs/BLENDER.md tells script authors about.
    r = undo
    assert r["plain_call"]["error"] is None
    assert r["undo_poll_after_plain_call"] is False


@needs_bpy
def test_panels_draw_without_error_in_every_state(tmp_path: Path) -> None:
    states = run_case("draw", tmp_path)
    for state, panels in states.items():
        if state.startswith("_"):
            continue
        for idname, log in panels.items():
            assert isinstance(log, list), f"{state}/{idname}: {log}"
    verify_labels = [e[1] for e in states["with_result"]["MESHMARK_PT_verify"]
                     if e[0] == "label"]
    assert "Watermark present" in verify_labels
    assert any(t.startswith("Correlation: 0.970") for t in verify_labels)
    assert "Bit errors: 1 / 32" in verify_labels
    assert any("False-positive probability: 1.2e-09" in t for t in verify_labels)
    assert "Message: ACME" in verify_labels
    absent = [e[1] for e in states["absent_result"]["MESHMARK_PT_verify"] if e[0] == "label"]
    assert "Watermark absent" in absent
    no_result = states["mesh_active"]["MESHMARK_PT_verify"]
    assert not any(e[0] == "label" for e in no_result)
    embed_props = [e[1] for e in states["mesh_active"]["MESHMARK_PT_embed"] if e[0] == "prop"]
    assert {"bits", "seed", "strength", "patch_size", "key_path"} <= set(embed_props)
    assert ("prop", "message") in [tuple(e) for e in
                                   states["message_object_source"]["MESHMARK_PT_embed"]]
    advanced = [e[1] for e in states["mesh_active"]["MESHMARK_PT_embed_advanced"]
                if e[0] == "prop"]
    assert advanced == ["band", "scheme", "tangential"]
    buttons = [e for e in states["two_selected"]["MESHMARK_PT_embed"] if e[0] == "operator"]
    assert len(buttons) == 2  # Embed, and Embed All 2 Selected
    single = [e for e in states["mesh_active"]["MESHMARK_PT_embed"] if e[0] == "operator"]
    assert len(single) == 1


@needs_bpy
@pytest.mark.parametrize("case, words", [
    ("no_object", "No object"),
    ("camera", "not a mesh"),
    ("modifier", "unapplied modifiers"),
    ("edit_mode", "Edit Mode"),
    ("too_small", "too small"),
    ("no_key_path", "key file path"),
    ("verify_missing_key", "Key file not found"),
    ("verify_corrupt_key", "not valid JSON"),
    ("verify_missing_original_file", "does not exist"),
    ("verify_wrong_original", "wrong original"),
    ("key_exists_again", "already exists"),
])
def test_bad_case_is_a_clean_error_report(bad, case: str, words: str) -> None:
    r = bad[case]
    assert r["result"] == ["ERROR"]
    assert words in r["error"]
    assert r["error"].count("\n") <= 1, "a report, not a traceback"


@needs_bpy
def test_failed_embed_changes_nothing_and_prints_no_traceback(bad) -> None:
    assert bad["modifier_unchanged"] and bad["too_small_no_key"]
    assert bad["plane_unchanged"] and bad["key_exists_unchanged"]
    assert bad["embed_good"]["error"] is None
    assert "Traceback" not in bad["_stderr"]


# ------------------------------------------------- issues 14 and 15 (Blender parity)


def parity(case: str, out: Path) -> dict[str, Any]:
    return run_case(case, out, script=PARITY)


def labels(log: list) -> list[str]:
    return [e[1] for e in log if e[0] == "label"]


@needs_bpy
def test_verify_all_selected_gives_one_row_per_object_and_a_failure_is_a_row(
        tmp_path: Path) -> None:
    r = parity("verify_selected", tmp_path)
    assert r["op"]["error"] is None, r["op"]
    states = {row["object"]: row["state"] for row in r["rows"]}
    assert states == {"Marked": "PRESENT", "Noisy": "PRESENT", "Clean": "ABSENT",
                      "Faceless": "FAILED"}  # the selected empty is no suspect
    failed = next(row for row in r["rows"] if row["state"] == "FAILED")
    assert "no faces" in failed["text"]
    assert not r["single_valid"]
    shown = labels(r["panel"])
    assert all(row["short"] in shown for row in r["rows"])
    for name in states:  # one report line each, and the summary
        assert any(f"'{name}'" in line for line in r["_stdout"].splitlines()), name
    assert "Verified 4 objects: 2 present, 1 absent, 1 failed" in r["_stdout"]
    assert r["single"]["error"] is None and r["rows_after_single"] == 0
    assert r["single_verdict"]["present"]


@needs_bpy
def test_verify_reads_the_evaluated_suspect_and_embed_still_refuses_modifiers(
        tmp_path: Path) -> None:
    r = parity("evaluated", tmp_path)
    assert r["plain"]["error"] is None and not r["plain_verdict"]["present"]
    assert r["snapped"]["error"] is None and r["snapped_verdict"]["present"], r["snapped"]
    assert r["data_unchanged"]
    assert r["subsurf"]["error"] is None, r["subsurf"]  # verified, not refused
    assert "unapplied modifiers" in (r["embed_with_modifier"]["error"] or "")
    assert r["posed"]["error"] is None and r["posed_verdict"]["present"], r["posed"]
    assert r["posed_after"] == r["posed_before"] and r["posed_before"][2][1] > 0  # smiling


@needs_bpy
def test_save_report_writes_the_cli_report_and_says_when_it_cannot(tmp_path: Path) -> None:
    r = parity("report", tmp_path)
    assert r["save"]["error"] is None, r["save"]
    html = r["html"]
    assert html.lstrip().lower().startswith("<!doctype html") and "data:image/png;base64," in html
    assert r["key_sha256"] in html  # the record: SHA-256 of the key file
    assert "http://" not in html and "https://" not in html  # self-contained
    assert r["verdict"]["present"]
    assert "already exists" in (r["again"]["error"] or "")
    assert r["overwrite"]["error"] is None
    err = r["unavailable"]["error"] or ""
    assert "Save Report needs jinja2 and matplotlib" in err and err.count("\n") <= 1
    assert not r["unavailable_wrote"]


@needs_bpy
def test_panel_shows_the_default_strength_and_embeds_within_an_mrms_budget(
        tmp_path: Path) -> None:
    r = parity("budget", tmp_path)
    default_strength, suggested = r["defaults"]
    assert r["strength_default"] == pytest.approx(default_strength, rel=1e-6)
    assert r["strength_min"] > 0 and f"{default_strength:g}" in r["strength_tooltip"]
    assert r["max_mrms_default"] == pytest.approx(suggested, rel=1e-6)
    assert ["prop", "max_mrms"] in r["panel"] and ["prop", "use_max_mrms"] in r["panel"]
    assert r["embed"]["error"] is None, r["embed"]
    assert 0.0097 <= r["mrms"] <= 0.01 * 1.001
    assert r["strength"] != pytest.approx(r["strength_default_key"])
    assert r["strength_default_key"] == pytest.approx(default_strength)
    assert "MRMS" in r["_stdout"]
    assert r["both"] and "not both" in r["both"]


@needs_bpy
def test_marking_an_already_marked_object_warns_in_panel_confirm_and_report(
        tmp_path: Path) -> None:
    r = parity("existing", tmp_path)
    assert r["invoke_fresh"] == ["EXECUTED"] and r["confirm_fresh"] == []
    assert not any("Already watermarked" in t for t in labels(r["panel_fresh"]))
    assert any("Already watermarked" in t for t in labels(r["panel_marked"]))
    assert r["invoke_marked"] == ["RUNNING_MODAL"] and len(r["confirm_marked"]) == 1
    assert "already carries a meshmark watermark" in r["confirm_marked"][0]["message"]
    assert r["again"]["error"] is None
    assert "Warning: 'Marked' already carries a meshmark watermark" in r["_stdout"]


@needs_bpy
def test_heat_map_toggle_writes_the_displacement_as_a_colour_attribute(tmp_path: Path) -> None:
    r = parity("heat", tmp_path)
    assert r["show"]["error"] is None, r["show"]
    assert r["attribute"] == ["FLOAT_COLOR", "POINT"] and r["active"]
    assert r["rank_correlation"] > 0.95  # brighter where the mark moved the vertex more
    low, high = r["colour_range"]
    assert low < 0.1 < 1.5 < high
    assert r["positions_unchanged"] and set(r["shading"]) <= {"VERTEX"}  # "Attribute"
    assert ["operator", "meshmark.heat_map"] in r["panel_shown"]
    assert r["hide"]["error"] is None and not r["attribute_after_hide"]
    assert "needs the marked mesh itself" in (r["other_mesh"]["error"] or "")
    assert "carries no meshmark key" in (r["no_original"]["error"] or "")


def _documented_signature(doc: str, name: str) -> list[list[Any]]:
    import ast
    import re

    m = re.search(rf"`{name}\((.*?)\)(?: -> [^`]*)?`", doc, re.S)
    assert m, f"docs/BLENDER.md does not document {name}(...)"
    out = []
    for part in (p.strip() for p in " ".join(m.group(1).split()).split(",")):
        if part in ("*", ""):
            continue
        arg, _, default = part.partition("=")
        out.append([arg, repr(ast.literal_eval(default)) if default else None])
    return out


@needs_bpy
def test_docs_document_the_api_signatures_and_operator_arguments(tmp_path: Path) -> None:
    import re

    r = parity("signatures", tmp_path)
    doc = (ROOT / "docs" / "BLENDER.md").read_text()
    for name, params in r["api"].items():
        assert _documented_signature(doc, name) == params, name
    for idname, props in r["operators"].items():
        m = re.search(rf"`{re.escape(idname)}` arguments: (.*?)\.\n", doc, re.S)
        assert m, f"docs/BLENDER.md does not list the arguments of {idname}"
        assert sorted(re.findall(r"`(\w+)`", m.group(1))) == props, idname
    for setting, default in r["settings_defaults"].items():
        word = "on" if default else "off"
        assert re.search(rf"\| `{setting}` \| {word} \|", doc), (setting, word)


# ------------------------------------------------------------------------- interop


@pytest.fixture(scope="module")
def cow_in_blender(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    shared_mesh("cow.obj")
    return run_case("cow", tmp_path_factory.mktemp("cow"))


@needs_bpy
def test_obj_import_keeps_vertex_order_and_cow_verifies_in_blender(cow_in_blender) -> None:
    r = cow_in_blender
    assert r["file_vertices"] == r["blender_vertices"] == 2903
    assert r["import_keeps_order"]
    assert r["embed"]["error"] is None and r["moved_max"] > 0
    assert r["present"]["present"] and r["present"]["correlation"] >= 0.8


@needs_bpy
def test_blender_watermark_exported_as_obj_verifies_with_the_cli(cow_in_blender) -> None:
    r = cow_in_blender
    assert r["export"] == ["FINISHED"]
    assert r["export_same_count"] and r["export_order_max_diff"] < 1e-5
    proc = meshmark_cli("verify", r["original_file"], r["exported"], "--key", r["key"], "--json")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["present"] is True and doc["correlation"] >= 0.8


@needs_bpy
def test_cli_watermark_verifies_in_blender_from_file_and_object(tmp_path: Path) -> None:
    cow = shared_mesh("cow.obj")
    marked, key = tmp_path / "cow_cli_wm.obj", tmp_path / "cow_cli.key.json"
    proc = meshmark_cli("embed", str(cow), str(marked), "--key", str(key), "--seed", "9")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    r = run_case("verify_file", tmp_path / "bl", str(cow), str(marked), str(key))
    assert r["file"]["error"] is None and r["object"]["error"] is None
    assert r["file_verdict"]["present"] and r["file_verdict"]["correlation"] >= 0.8
    assert r["object_verdict"]["present"] and r["object_verdict"]["correlation"] >= 0.8
    assert r["negative"]["error"] is None and not r["negative_verdict"]["present"]


# ------------------------------------------------------------------- built extension


@needs_bpy
def test_built_linux_zip_installs_enables_and_embeds_with_its_bundled_core(
        tmp_path: Path) -> None:
    if shutil.which("pip") is None and subprocess.run(
            [sys.executable, "-m", "pip", "--version"], capture_output=True).returncode:
        pytest.skip("pip is not available to download the wheels")
    try:
        zips = build.build(["linux-x64"], ("3.11",), dist=tmp_path / "dist",
                           stage_root=tmp_path / "stage", log=lambda *_: None)
    except build.BuildError as exc:
        if "pip download" in str(exc):
            pytest.skip(f"cannot download the scipy/pymetis wheels (no network?): {exc}")
        raise
    assert [z.name for z in zips] == ["meshmark-0.1.0-linux_x64.zip"]
    home = tmp_path / "home"
    home.mkdir()
    r = run_case("installed", tmp_path / "out", str(zips[0]), env={"HOME": str(home)},
                 script=PARITY)
    assert r["install"]["error"] is None
    assert r["enabled"] and r["loaded"]
    assert r["extensions_dir"].startswith(str(home))
    assert {"scipy", "pymetis", "jinja2", "markupsafe", "matplotlib", "PIL", "contourpy",
            "kiwisolver"} <= set(r["wheels_installed"])
    assert "numpy" not in r["wheels_installed"]
    assert r["core_source"] == "bundled"
    assert r["core_file"].startswith(str(home))
    assert r["embed"]["error"] is None and r["moved_max"] > 0
    assert r["present"]["present"]
    assert r["report"]["error"] is None and r["report_written"], r["report"]
    libraries = r["report_libraries"]  # the bundled wheels import on their own
    assert len(libraries) == 2 and all(p.startswith(str(home)) for p in libraries), libraries
    assert r["heat"]["error"] is None, r["heat"]
