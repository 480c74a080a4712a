"""Issue 15 part 2: USD (``.usd``, ``.usda``, ``.usdc``, ``.usdz``) read for verification.

The files are made in code with usd-core (``pxr``); the reader runs it in a child process
(``meshmark.formats.usd``), so a crash of the USD library is one line and exit 2.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import meshmark
from meshlab_filters.cli import main
from meshmark.errors import MeshError
from meshmark.formats import load_mesh, save_mesh
from meshmark.formats import usd as usd_mod

from .conftest import shared_mesh

pxr = pytest.importorskip("pxr")
from pxr import Gf, Sdf, Usd, UsdGeom, UsdUtils, Vt  # noqa: E402


def define_mesh(stage, path: str, V: np.ndarray, faces: list[list[int]] | np.ndarray,
                **attrs) -> UsdGeom.Mesh:
    """A Mesh prim with points V and polygon faces (any lengths)."""
    m = UsdGeom.Mesh.Define(stage, path)
    m.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(np.asarray(V, dtype=np.float32)))
    faces = [list(map(int, f)) for f in faces]
    m.GetFaceVertexCountsAttr().Set(Vt.IntArray([len(f) for f in faces]))
    m.GetFaceVertexIndicesAttr().Set(Vt.IntArray([i for f in faces for i in f]))
    if "holes" in attrs:
        m.GetHoleIndicesAttr().Set(Vt.IntArray(attrs["holes"]))
    if "orientation" in attrs:
        m.GetOrientationAttr().Set(attrs["orientation"])
    if "purpose" in attrs:
        m.GetPurposeAttr().Set(attrs["purpose"])
    if attrs.get("invisible"):
        m.MakeInvisible()
    return m


def new_stage(path: Path, *, up_axis: str = "Z", meters_per_unit: float = 0.01):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, up_axis)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    return stage


def posed_xform(stage, path: str, t=(0.3, -2.0, 1.0), r=(10.0, 35.0, -20.0), s=1.7):
    x = UsdGeom.Xform.Define(stage, path)
    x.AddTranslateOp().Set(Gf.Vec3d(*t))
    x.AddRotateXYZOp().Set(Gf.Vec3f(*r))
    x.AddScaleOp().Set(Gf.Vec3f(s, s, s))
    return x


def world(stage, prim_path: str) -> np.ndarray:
    """4×4 acting on column vectors (pxr's row-vector matrix, transposed)."""
    M = UsdGeom.Xformable(stage.GetPrimAtPath(prim_path)).ComputeLocalToWorldTransform(
        Usd.TimeCode.Default())
    return np.array(M).T


QUAD = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0]], float)


def test_polygons_holes_transforms_and_winding_are_read(tmp_path):
    p = tmp_path / "quads.usda"
    stage = new_stage(p)
    posed_xform(stage, "/World")
    define_mesh(stage, "/World/M", QUAD, [[0, 1, 2, 3], [1, 4, 5, 2], [0, 2, 3]],
                holes=[2])
    stage.Save()
    m = load_mesh(p)
    M = world(stage, "/World/M")
    expected = QUAD @ M[:3, :3].T + M[:3, 3]
    np.testing.assert_allclose(m.V, expected, atol=1e-5)
    # the two quads fan-triangulated (as OBJ quads are), the hole face dropped
    assert m.F.tolist() == [[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2]]
    assert m.ext == "usda" and not m.patchable

    # leftHanded orientation flips the winding back; a mirroring transform too; both: none
    for name, orientation, scale in (("lh", "leftHanded", 1.0), ("mirror", "rightHanded", -1.0),
                                     ("both", "leftHanded", -1.0)):
        q = tmp_path / f"{name}.usda"
        st = new_stage(q)
        posed_xform(st, "/W", s=scale)
        define_mesh(st, "/W/M", QUAD, [[0, 1, 2, 3]], orientation=orientation)
        st.Save()
        flipped = load_mesh(q).F.tolist() == [[0, 2, 1], [0, 3, 2]]
        assert flipped == (name != "both"), name


def test_every_drawn_mesh_is_read_in_the_world_frame_and_welded_like_a_gltf(tmp_path):
    p = tmp_path / "scene.usda"
    stage = new_stage(p)
    posed_xform(stage, "/World")
    # two meshes sharing an edge (positions (1,0,0), (1,1,0)): welded into one surface
    define_mesh(stage, "/World/A", QUAD[:4], [[0, 1, 2, 3]])
    define_mesh(stage, "/World/B", QUAD[[1, 4, 5, 2]], [[0, 1, 2, 3]])
    define_mesh(stage, "/World/Hidden", QUAD + 5, [[0, 1, 2]], invisible=True)
    define_mesh(stage, "/World/Guide", QUAD + 7, [[0, 1, 2]], purpose="guide")
    define_mesh(stage, "/World/Proxy", QUAD + 9, [[0, 1, 2]], purpose="proxy")
    # an instanceable reference to a class prim: each instance is read at its place
    proto = UsdGeom.Mesh.Define(stage, "/Proto/M")
    stage.GetPrimAtPath("/Proto").SetSpecifier(Sdf.SpecifierClass)
    proto.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(QUAD[:3].astype(np.float32) + 20))
    proto.GetFaceVertexCountsAttr().Set(Vt.IntArray([3]))
    proto.GetFaceVertexIndicesAttr().Set(Vt.IntArray([0, 1, 2]))
    for i in range(2):
        inst = UsdGeom.Xform.Define(stage, f"/World/Inst{i}")
        inst.AddTranslateOp().Set(Gf.Vec3d(0, 0, 10 * i))
        inst.GetPrim().GetReferences().AddInternalReference("/Proto")
        inst.GetPrim().SetInstanceable(True)
    stage.Save()
    m = load_mesh(p)
    assert len(m.V) == 6 + 2 * 3 and len(m.F) == 4 + 2
    # every file kind reads the same: crate and package
    crate, package = tmp_path / "scene.usdc", tmp_path / "scene.usdz"
    stage.Export(str(crate))
    assert UsdUtils.CreateNewUsdzPackage(str(crate), str(package))
    for other in (crate, package):
        o = load_mesh(other)
        np.testing.assert_array_equal(o.V, m.V)
        np.testing.assert_array_equal(o.F, m.F)


def test_references_inside_the_folder_are_followed_and_others_refused(tmp_path):
    part = tmp_path / "part.usda"
    st = new_stage(part)
    UsdGeom.Xform.Define(st, "/Part")
    define_mesh(st, "/Part/M", QUAD, [[0, 1, 2, 3]])
    st.SetDefaultPrim(st.GetPrimAtPath("/Part"))
    st.Save()
    (tmp_path / "sub").mkdir()
    for name, asset, ok in (("inside", "./part.usda", True), ("up", "../part.usda", False),
                            ("absolute", str(part), False), ("missing", "nope.usda", False),
                            ("scheme", "http://example.invalid/x.usda", False)):
        p = (tmp_path / "sub" if name == "up" else tmp_path) / f"{name}.usda"
        p.write_text(f'#usda 1.0\ndef Xform "W" (\n    references = @{asset}@\n)\n{{\n}}\n')
        if ok:
            assert load_mesh(p).F.tolist() == [[0, 1, 2], [0, 2, 3]]
        else:
            with pytest.raises(MeshError, match=f"cannot read mesh .*{name}.usda: it refers"):
                load_mesh(p)


@pytest.fixture(scope="module")
def marked_cow(tmp_path_factory):
    """cow.obj (shared), its marked copy as a posed USD suspect of two Mesh prims, the
    original as USD, the key and another seed's key."""
    folder = tmp_path_factory.mktemp("usd")
    src = shared_mesh("cow.obj")
    V0, F0 = load_mesh(src).V, load_mesh(src).F
    V_w, key = meshmark.embed(V0, F0, seed=7)
    key.save(folder / "key.json")
    meshmark.embed(V0, F0, seed=8)[1].save(folder / "other.json")

    def write(path: Path, V: np.ndarray) -> Path:
        stage = new_stage(path)                 # centimetres, Z up: not applied, no matter
        posed_xform(stage, "/World")
        half = len(F0) // 2                     # two prims, the cut's vertices copied
        for i, faces in enumerate((F0[:half], F0[half:])):
            used, local = np.unique(faces, return_inverse=True)
            define_mesh(stage, f"/World/Part{i}", V[used], local.reshape(-1, 3))
        stage.Save()
        return path

    return {"original": src, "suspect": write(folder / "suspect.usda", V_w),
            "unmarked": write(folder / "unmarked.usda", V0), "key": folder / "key.json",
            "other": folder / "other.json", "folder": folder}


def test_cli_verifies_a_usd_suspect_of_an_obj_original(marked_cow, capsys):
    m = marked_cow
    capsys.readouterr()
    assert main(["verify", str(m["original"]), str(m["suspect"]), "--key", str(m["key"])]) == 0
    assert capsys.readouterr().out.startswith("watermark PRESENT")
    # negatives: another key on the marked copy, and the unmarked original as USD
    for suspect, key in ((m["suspect"], m["other"]), (m["unmarked"], m["key"])):
        assert main(["verify", str(m["original"]), str(suspect), "--key", str(key)]) == 1
        assert capsys.readouterr().out.startswith("watermark absent")


BAD_USDA = {
    "syntax": '#usda 1.0\ndef Mesh "M" {\n  point3f[] points = [(0,0,0), (1,0\n}\n',
    "counts": ('#usda 1.0\ndef Mesh "M" {\n  point3f[] points = [(0,0,0),(1,0,0),(0,1,0)]\n'
               '  int[] faceVertexCounts = [4]\n  int[] faceVertexIndices = [0,1,2]\n}\n'),
    "index": ('#usda 1.0\ndef Mesh "M" {\n  point3f[] points = [(0,0,0),(1,0,0),(0,1,0)]\n'
              '  int[] faceVertexCounts = [3]\n  int[] faceVertexIndices = [0,1,7]\n}\n'),
    "nan": ('#usda 1.0\ndef Mesh "M" {\n  point3f[] points = [(0,0,0),(1,0,nan),(0,1,0)]\n'
            '  int[] faceVertexCounts = [3]\n  int[] faceVertexIndices = [0,1,2]\n}\n'),
    "no mesh": '#usda 1.0\ndef Xform "W" {\n}\n',
    "clips": ('#usda 1.0\ndef Mesh "M" (\n  clips = {\n    dictionary default = {\n'
              '      asset[] assetPaths = [@/etc/passwd@]\n      string primPath = "/M"\n'
              '      double2[] active = [(0, 0)]\n    }\n  }\n)\n{\n}\n'),
    # usd-core 26.11 dies of SIGSEGV on this in-process; the child's crash is one line
    "crash": ('#usda 1.0\n(\n customLayerData = {\n' + 'dictionary a = {\n' * 100_000
              + '}\n' * 100_000 + '}\n)\n'),
}


@pytest.mark.parametrize("case", sorted(BAD_USDA) + ["truncated crate", "random bytes"])
def test_malformed_usd_is_one_line_and_exit_2(marked_cow, tmp_path, capsys, case):
    from .test_hostile import assert_refused

    if case == "truncated crate":
        bad = tmp_path / "bad.usdc"
        stage = Usd.Stage.Open(str(marked_cow["suspect"]))
        stage.Export(str(tmp_path / "full.usdc"))
        bad.write_bytes((tmp_path / "full.usdc").read_bytes()[:5000])
    elif case == "random bytes":
        bad = tmp_path / "bad.usd"
        bad.write_bytes(np.random.default_rng(1).bytes(4096))
    else:
        bad = tmp_path / "bad.usda"
        bad.write_text(BAD_USDA[case])
    capsys.readouterr()
    code = main(["verify", str(marked_cow["original"]), str(bad), "--key",
                 str(marked_cow["key"])])
    assert_refused(code, capsys.readouterr().err.strip(), "cannot read mesh", "bad.usd")


def test_missing_usd_core_a_hang_and_usd_outputs_are_one_line(marked_cow, tmp_path, capsys,
                                                              monkeypatch):
    from .test_hostile import assert_refused

    m = marked_cow
    argv = ["verify", str(m["original"]), str(m["suspect"]), "--key", str(m["key"])]
    with monkeypatch.context() as mp:
        mp.setattr(usd_mod, "usd_core_available", lambda: False)
        capsys.readouterr()
        code = main(argv)
        assert_refused(code, capsys.readouterr().err.strip(),
                       "reading USD needs usd-core: pip install usd-core")
    with monkeypatch.context() as mp:  # a reader that hangs is stopped in bounded time
        mp.setattr(usd_mod, "USD_TIMEOUT_S", 0.5)
        mp.setattr(usd_mod, "child_command",
                   lambda path, limit: ["sleep", "30"])
        code = main(argv)
        assert_refused(code, capsys.readouterr().err.strip(), "longer than 0.5 s")
    # USD is never written: refused before the work, nothing written
    out, key = tmp_path / "out.usda", tmp_path / "k.json"
    code = main(["embed", str(m["original"]), str(out), "--key", str(key)])
    assert_refused(code, capsys.readouterr().err.strip(), "does not write them")
    assert not out.exists() and not key.exists()
    with pytest.raises(MeshError, match="does not write them"):
        save_mesh(QUAD, np.array([[0, 1, 2]]), tmp_path / "x.usdc")
