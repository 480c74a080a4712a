"""Mesh file I/O: exact vertex records in, patched files out, clear errors, atomic writes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pymeshlab
import pytest

from meshlab_filters.io import atomic_write, load_mesh, save_mesh, save_mesh_like
from meshmark.errors import FileError, MeshError

MESHES = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"

# Vertex and face records of each file, from ../shared/meshes/SOURCES.md.
COUNTS = {
    "cow.obj": (2903, 5804),
    "camel.off": (9770, 19536),
    "elephant.obj": (6034, 12064),
    "stanford-bunny.obj": (35947, 69451),
    "decimated-max.obj": (5272, 10540),
    "rocker-arm.obj": (10044, 20088),
    "hand_closed.obj": (7993, 15982),
    "armadillo.obj": (14587, 29170),
    "fandisk.obj": (6475, 12946),
    "block.off": (2132, 4272),
    "igea.ply": (134345, 268686),
    "venus-original.off": (50002, 100000),
    "DRAGON_F.off": (54296, 108588),
    "camelhead.off": (11381, 22704),
    "plane_holes.obj": (8519, 16747),
    "human_neutral.obj": (10475, 20908),
    "ogre.obj": (62194, 124008),
    "spot.obj": (2930, 5856),
    "homer.obj": (6002, 12000),
    "beetle.obj": (1148, 2053),
}


def shared(name: str) -> Path:
    path = MESHES / name
    if not path.exists():
        pytest.skip(f"shared mesh {path} is not available")
    return path


def folder_listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# A small OBJ with everything a watermarked copy must keep: comments, a material line,
# texture coordinates, normals, a quad, a group, a negative (relative) index and an
# unreferenced vertex.
SMALL_OBJ = """\
# small test object
mtllib test.mtl
o thing
v 0 0 0
v 1.0 0 0
v 1 1 0 0.5 0.25 0.125
v 0 1 0
v 0.1 0.2 0.3
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vn 0 0 1
g top
usemtl red
f 1/1/1 2/2/1 3/3/1 4/4/1
f -5/1/1 -3/3/1 2/2/1
"""


@pytest.fixture
def small_obj(tmp_path: Path) -> Path:
    path = tmp_path / "small.obj"
    path.write_text(SMALL_OBJ)
    return path


# ----------------------------------------------------------------------------- loading


@pytest.mark.parametrize("name", sorted(COUNTS))
def test_shared_mesh_loads_with_the_files_vertex_and_face_record_counts(name: str) -> None:
    mesh = load_mesh(shared(name))
    n_v, n_f = COUNTS[name]
    assert mesh.V.shape == (n_v, 3) and mesh.V.dtype == np.float64
    assert mesh.F.shape == (n_f, 3) and mesh.F.dtype == np.int64
    assert mesh.F.min() >= 0 and mesh.F.max() < n_v
    assert np.isfinite(mesh.V).all()


def test_bunny_keeps_its_1113_unreferenced_vertices_in_place() -> None:
    mesh = load_mesh(shared("stanford-bunny.obj"))
    referenced = np.zeros(len(mesh.V), dtype=bool)
    referenced[mesh.F.ravel()] = True
    assert int((~referenced).sum()) == 1113
    first = next(line for line in shared("stanford-bunny.obj").read_text().splitlines()
                 if line.startswith("v "))
    assert mesh.V[0].tolist() == [float(t) for t in first.split()[1:4]]


def test_igea_tristrips_decode_to_a_closed_consistently_oriented_surface() -> None:
    mesh = load_mesh(shared("igea.ply"))
    assert mesh.coord_dtype == np.float32
    F = mesh.F
    directed = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    # closed and consistently wound: each directed edge once, its reverse once
    _, counts = np.unique(directed, axis=0, return_counts=True)
    assert counts.max() == 1
    keys = set(map(tuple, directed.tolist()))
    assert all((b, a) in keys for a, b in directed[:5000].tolist())
    und = np.unique(np.sort(directed, axis=1), axis=0)
    assert len(mesh.V) - len(und) + len(F) == 2  # genus 0


@pytest.mark.parametrize("name", ["igea.ply", "spot.obj", "camel.off", "human_neutral.obj"])
def test_native_loader_agrees_with_pymeshlab_on_valid_files(name: str) -> None:
    mesh = load_mesh(shared(name))
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(shared(name)))
    ref = ms.current_mesh()
    assert np.array_equal(mesh.V, ref.vertex_matrix())
    assert np.array_equal(mesh.F, ref.face_matrix())


def test_obj_quads_are_fan_triangulated_and_relative_indices_resolved(small_obj: Path) -> None:
    mesh = load_mesh(small_obj)
    assert mesh.V.shape == (5, 3)  # the unreferenced fifth vertex stays
    assert mesh.V[2].tolist() == [1.0, 1.0, 0.0]  # colour values after x y z are not coords
    assert mesh.F.tolist() == [[0, 1, 2], [0, 2, 3], [0, 2, 1]]
    assert mesh.n_face_records == 2


def test_obj_negative_index_counts_back_from_the_last_vertex_defined(tmp_path: Path) -> None:
    path = tmp_path / "neg.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 5 5 5\nf 4 -3 -2\n")
    mesh = load_mesh(path)
    assert mesh.F.tolist() == [[0, 1, 2], [3, 1, 2]]


def test_obj_with_crlf_line_ends_and_tabs_loads(tmp_path: Path) -> None:
    path = tmp_path / "crlf.obj"
    path.write_bytes(b"v\t0 0 0\r\n  v 1 0 0\r\nv 0 1 0\r\nf 1 2 3\r\n")
    mesh = load_mesh(path)
    assert mesh.V.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    assert mesh.F.tolist() == [[0, 1, 2]]


def test_stl_vertices_are_unified_in_order_of_first_appearance(tmp_path: Path) -> None:
    mesh = load_mesh(shared("cow.obj"))
    out = save_mesh(mesh.V, mesh.F, tmp_path / "cow.stl")
    stl = load_mesh(out)
    order = mesh.F.ravel()[np.sort(np.unique(mesh.F.ravel(), return_index=True)[1])]
    assert stl.V.shape == mesh.V.shape and stl.coord_dtype == np.float32
    assert np.array_equal(stl.V, mesh.V[order].astype(np.float32).astype(np.float64))


# ----------------------------------------------------------------------------- errors


def _write(path: Path, data: bytes | str) -> Path:
    if isinstance(data, str):
        data = data.encode()
    path.write_bytes(data)
    return path


BAD_INPUTS = {
    "empty.obj": (b"", "empty"),
    "garbage.ply": (bytes(range(256)) * 4, "not a PLY"),
    "garbage.off": (b"hello world\nfoo\n", "not an OFF"),
    "garbage.obj": (b"\x00\x01 binary junk \xff\n", "no vertex"),
    "words.obj": (b"v 0 0 0\nv 1 zero 0\nv 0 1 0\nf 1 2 3\n", "bad vertex"),
    "nan.obj": (b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", "vertex 2 has a non-finite"),
    "inf.off": (b"OFF\n3 1 0\n0 0 0\n1 inf 0\n0 1 0\n3 0 1 2\n", "non-finite"),
    "nan_ascii.ply": (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n"
                      b"property float y\nproperty float z\nelement face 1\n"
                      b"property list uchar int vertex_indices\nend_header\n"
                      b"0 0 0\n1 0 nan\n0 1 0\n3 0 1 2\n", "non-finite"),
    "nofaces.obj": (b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no faces"),
    "nofaces.off": (b"OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n", "no faces"),
    "range.obj": (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n", "index 6"),
    "range.off": (b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n", "index 3"),
    "negative.off": (b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 -1 2\n", "index -1"),
    "zero.obj": (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", "index 0"),
    "twoverts.obj": (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", "2 vertices"),
    "short_v.obj": (b"v 0 0 0\nv 1 0\nv 0 1 0\nf 1 2 3\n", "fewer than 3"),
    "short.off": (b"OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", "truncated"),
    "cutface.off": (b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1\n", "truncated"),
    "unknown.xyzq": (b"v 0 0 0\n", "unknown mesh format"),
    "noext": (b"v 0 0 0\n", "no file extension"),
}


@pytest.mark.parametrize("name", sorted(BAD_INPUTS))
def test_bad_input_raises_one_mesh_error_naming_the_file(tmp_path: Path, name: str) -> None:
    data, words = BAD_INPUTS[name]
    path = _write(tmp_path / name, data)
    with pytest.raises(MeshError) as info:
        load_mesh(path)
    message = str(info.value)
    assert "\n" not in message
    assert str(path) in message
    assert words in message


def test_missing_file_and_directory_are_mesh_errors(tmp_path: Path) -> None:
    with pytest.raises(MeshError, match="does not exist"):
        load_mesh(tmp_path / "missing.obj")
    folder = tmp_path / "folder.obj"
    folder.mkdir()  # pymeshlab itself loops forever on a directory
    with pytest.raises(MeshError, match="directory"):
        load_mesh(folder)


@pytest.mark.parametrize("cut", [300, 1_000_000, -1000])
def test_truncated_binary_ply_is_rejected(tmp_path: Path, cut: int) -> None:
    data = shared("igea.ply").read_bytes()
    path = _write(tmp_path / "cut.ply", data[:cut])
    with pytest.raises(MeshError, match="truncated"):
        load_mesh(path)


def test_obj_cut_short_is_detected_from_meshlab_count_comments(tmp_path: Path) -> None:
    data = shared("cow.obj").read_bytes()  # carries "# Vertices: 2903" / "# Faces: 5804"
    half = len(data) // 2
    for cut in (half, data.rindex(b"\n", 0, half) + 1):  # mid-line, at a line end
        path = _write(tmp_path / "cut.obj", data[:cut])
        with pytest.raises(MeshError, match="truncated"):
            load_mesh(path)


def test_obj_cut_in_its_vertex_block_is_detected_by_face_indices(tmp_path: Path) -> None:
    lines = shared("spot.obj").read_text().splitlines(keepends=True)
    v_seen, kept = 0, []
    for line in lines:
        if line.startswith("v "):
            v_seen += 1
            if v_seen > 2000:
                continue
        kept.append(line)
    path = _write(tmp_path / "holes.obj", "".join(kept))
    with pytest.raises(MeshError, match="outside"):
        load_mesh(path)


# ----------------------------------------------------------------------------- round trips


def _perturbed(V: np.ndarray, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return V + rng.normal(scale=1e-3, size=V.shape) * np.pi


def test_obj_round_trip_is_exact_and_keeps_quads_uvs_normals_and_comments(
        small_obj: Path, tmp_path: Path) -> None:
    mesh = load_mesh(small_obj)
    V_new = _perturbed(mesh.V)
    out = save_mesh_like(mesh, V_new, tmp_path / "out.obj")
    back = load_mesh(out)
    assert np.array_equal(back.V, V_new)
    assert np.array_equal(back.F, mesh.F)
    old = small_obj.read_text().splitlines()
    new = out.read_text().splitlines()
    assert len(old) == len(new)
    for a, b in zip(old, new, strict=True):
        if a.startswith("v "):
            # only the coordinates change; extra values (here a colour) stay
            assert b.split()[4:] == a.split()[4:]
        else:
            assert a == b  # vt, vn, f (quad), g, usemtl, mtllib, comments: byte for byte


def test_off_round_trip_is_exact_and_keeps_faces_and_comments(tmp_path: Path) -> None:
    src = _write(tmp_path / "quad.off",
                 "OFF\n# a comment\n5 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n\n9 9 9\n"
                 "4 0 1 2 3 255 0 0\n3 0 2 4\n")
    mesh = load_mesh(src)
    assert mesh.F.tolist() == [[0, 1, 2], [0, 2, 3], [0, 2, 4]]
    V_new = _perturbed(mesh.V, 1)
    out = save_mesh_like(mesh, V_new, tmp_path / "out.off")
    assert np.array_equal(load_mesh(out).V, V_new)
    assert out.read_text().splitlines()[-2:] == ["4 0 1 2 3 255 0 0", "3 0 2 4"]
    assert "# a comment" in out.read_text()


def test_shared_off_round_trip_is_exact(tmp_path: Path) -> None:
    mesh = load_mesh(shared("block.off"))
    V_new = _perturbed(mesh.V, 2)
    back = load_mesh(save_mesh_like(mesh, V_new, tmp_path / "block.off"))
    assert np.array_equal(back.V, V_new) and np.array_equal(back.F, mesh.F)


def test_ascii_ply_round_trip_is_exact_and_keeps_colours(tmp_path: Path) -> None:
    src = _write(tmp_path / "c.ply",
                 "ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 4\n"
                 "property float x\nproperty float y\nproperty float z\n"
                 "property uchar red\nproperty uchar green\nproperty uchar blue\n"
                 "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
                 "0 0 0 255 0 0\n1 0 0 0 255 0\n1 1 0 0 0 255\n0 1 0 9 9 9\n4 0 1 2 3\n")
    mesh = load_mesh(src)
    assert mesh.F.tolist() == [[0, 1, 2], [0, 2, 3]]
    V_new = _perturbed(mesh.V, 3)
    out = save_mesh_like(mesh, V_new, tmp_path / "out.ply")
    assert np.array_equal(load_mesh(out).V, V_new)
    lines = out.read_text().splitlines()
    assert [ln.split()[3:] for ln in lines[-5:-1]] == [["255", "0", "0"], ["0", "255", "0"],
                                                       ["0", "0", "255"], ["9", "9", "9"]]
    assert lines[:13] == src.read_text().splitlines()[:13] and lines[-1] == "4 0 1 2 3"


def test_binary_float32_ply_stays_float32_with_everything_else_byte_identical(
        tmp_path: Path) -> None:
    src = shared("igea.ply")
    mesh = load_mesh(src)
    V_new = _perturbed(mesh.V, 4)
    out = save_mesh_like(mesh, V_new, tmp_path / "igea.ply")
    old, new = src.read_bytes(), out.read_bytes()
    assert len(old) == len(new)
    header = old.index(b"end_header\n") + len(b"end_header\n")
    vertex_bytes = 12 * len(mesh.V)
    assert new[:header] == old[:header]
    assert new[header + vertex_bytes:] == old[header + vertex_bytes:]  # the tristrips
    back = load_mesh(out)
    assert np.array_equal(back.V, V_new.astype(np.float32).astype(np.float64))
    assert np.array_equal(back.F, mesh.F)


def test_binary_double_ply_round_trip_is_exact(tmp_path: Path) -> None:
    mesh = load_mesh(shared("cow.obj"))
    src = save_mesh(mesh.V, mesh.F, tmp_path / "cow.ply")
    ply = load_mesh(src)
    assert ply.coord_dtype == np.float64 and np.array_equal(ply.V, mesh.V)
    V_new = _perturbed(mesh.V, 5)
    back = load_mesh(save_mesh_like(ply, V_new, tmp_path / "cow_wm.ply"))
    assert np.array_equal(back.V, V_new) and np.array_equal(back.F, mesh.F)


def test_shared_obj_with_uvs_keeps_vertex_order_and_count(tmp_path: Path) -> None:
    mesh = load_mesh(shared("spot.obj"))
    V_new = _perturbed(mesh.V, 6)
    out = save_mesh_like(mesh, V_new, tmp_path / "spot.obj")
    back = load_mesh(out)
    assert np.array_equal(back.V, V_new) and np.array_equal(back.F, mesh.F)
    old_vt = [ln for ln in shared("spot.obj").read_text().splitlines() if ln.startswith("vt")]
    new_vt = [ln for ln in out.read_text().splitlines() if ln.startswith("vt")]
    assert old_vt == new_vt and len(old_vt) > 0


@pytest.mark.parametrize("ext", ["off", "ply", "stl"])
def test_save_mesh_like_to_another_format_writes_the_triangles(small_obj: Path,
                                                               tmp_path: Path,
                                                               ext: str) -> None:
    mesh = load_mesh(small_obj)
    V_new = _perturbed(mesh.V, 7)
    back = load_mesh(save_mesh_like(mesh, V_new, tmp_path / f"converted.{ext}"))
    if ext == "stl":  # no shared or unreferenced vertices in STL; float32 storage
        assert len(back.V) == 4 and len(back.F) == len(mesh.F)
        assert np.allclose(back.V, V_new[:4], atol=1e-6)
    else:
        assert np.array_equal(back.V, V_new) and np.array_equal(back.F, mesh.F)


@pytest.mark.parametrize("ext", ["obj", "off", "ply"])
def test_save_mesh_writes_float64_exactly(tmp_path: Path, ext: str) -> None:
    rng = np.random.default_rng(8)
    V = rng.normal(size=(50, 3)) * 10.0 ** rng.integers(-9, 9, size=(50, 1))
    F = rng.integers(0, 50, size=(80, 3))
    back = load_mesh(save_mesh(V, F, tmp_path / f"m.{ext}"))
    assert np.array_equal(back.V, V) and np.array_equal(back.F, F)


def test_save_mesh_like_rejects_wrong_shape_and_nan(small_obj: Path, tmp_path: Path) -> None:
    mesh = load_mesh(small_obj)
    with pytest.raises(MeshError, match="5 vertices"):
        save_mesh_like(mesh, mesh.V[:4], tmp_path / "a.obj")
    bad = mesh.V.copy()
    bad[1, 1] = np.nan
    with pytest.raises(MeshError, match="NaN"):
        save_mesh_like(mesh, bad, tmp_path / "b.obj")
    assert folder_listing(tmp_path) == ["small.obj"]


# ----------------------------------------------------------------------------- writes


def test_existing_output_is_kept_unless_force(small_obj: Path, tmp_path: Path) -> None:
    mesh = load_mesh(small_obj)
    out = tmp_path / "out.obj"
    out.write_text("precious")
    with pytest.raises(FileError, match="exists; use --force"):
        save_mesh_like(mesh, mesh.V + 1, out)
    with pytest.raises(FileError, match="exists; use --force"):
        save_mesh(mesh.V, mesh.F, out)
    assert out.read_text() == "precious"
    save_mesh_like(mesh, mesh.V + 1, out, force=True)
    assert np.array_equal(load_mesh(out).V, mesh.V + 1)


def test_input_file_is_never_overwritten_without_force(small_obj: Path) -> None:
    mesh = load_mesh(small_obj)
    with pytest.raises(FileError, match="input file"):
        save_mesh_like(mesh, mesh.V + 1, small_obj)
    assert small_obj.read_text() == SMALL_OBJ
    save_mesh_like(mesh, mesh.V + 1, small_obj, force=True)
    assert np.array_equal(load_mesh(small_obj).V, mesh.V + 1)


def test_missing_output_folder_is_an_error_and_nothing_is_written(small_obj: Path,
                                                                  tmp_path: Path) -> None:
    mesh = load_mesh(small_obj)
    target = tmp_path / "nope" / "out.obj"
    for write in (lambda: save_mesh_like(mesh, mesh.V, target),
                  lambda: save_mesh(mesh.V, mesh.F, target.with_suffix(".stl")),
                  lambda: atomic_write(target.with_suffix(".json"), "{}")):
        with pytest.raises(FileError, match="does not exist"):
            write()
    assert not (tmp_path / "nope").exists()


def test_writes_leave_no_temporary_files(small_obj: Path, tmp_path: Path) -> None:
    mesh = load_mesh(small_obj)
    save_mesh_like(mesh, mesh.V, tmp_path / "a.obj")
    save_mesh(mesh.V, mesh.F, tmp_path / "b.stl")
    save_mesh(mesh.V, mesh.F, tmp_path / "c.ply")
    atomic_write(tmp_path / "d.json", '{"k": 1}')
    with pytest.raises(MeshError, match="unknown mesh format"):
        save_mesh(mesh.V, mesh.F, tmp_path / "e.xyzq")  # pymeshlab fails after the temp
    assert folder_listing(tmp_path) == ["a.obj", "b.stl", "c.ply", "d.json", "small.obj"]


def test_written_files_get_ordinary_permissions_not_private_temp_ones(tmp_path: Path) -> None:
    mask = os.umask(0o022)
    os.umask(mask)
    path = atomic_write(tmp_path / "k.json", "{}")
    mesh = save_mesh(np.eye(3), np.array([[0, 1, 2]]), tmp_path / "m.stl")
    for p in (path, mesh):
        assert p.stat().st_mode & 0o777 == 0o666 & ~mask


def test_atomic_write_writes_text_and_bytes_and_respects_force(tmp_path: Path) -> None:
    path = tmp_path / "key.json"
    atomic_write(path, "héllo")
    assert path.read_text(encoding="utf-8") == "héllo"
    with pytest.raises(FileError, match="exists; use --force"):
        atomic_write(path, b"other")
    atomic_write(path, b"\x00\x01", force=True)
    assert path.read_bytes() == b"\x00\x01"
    assert os.listdir(tmp_path) == ["key.json"]


def test_atomic_write_keeps_the_old_file_when_the_write_fails(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "key.json"
    path.write_text("old")

    def broken_fsync(fd: int) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(OSError, match="No space"):
        atomic_write(path, "new", force=True)
    assert path.read_text() == "old"
    assert os.listdir(tmp_path) == ["key.json"]
