"""glTF/GLB: read (meshmark.formats.gltf), write-like, positions only (gltf_write),
embed/verify per mesh (meshmark.usecases_gltf)."""

from __future__ import annotations

import base64
import io
import json
import struct
from pathlib import Path

import numpy as np
import pygltflib
import pytest

import meshmark
from meshmark.errors import FileError, MeshError
from meshmark.formats import gltf_container
from meshmark.formats.gltf import load_gltf_mesh, read_gltf
from meshmark.formats.gltf_write import write_gltf_like
from meshmark.usecases_gltf import embed_gltf, gltf_key_paths, verify_gltf
from meshmark.welding import weld

from .conftest import grid_mesh
from .test_welding import split_along, split_cow


def _png_bytes() -> bytes:
    """A real 4×4 PNG texture (so image bytes can be compared after a round trip)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    plt.imsave(buf, np.random.default_rng(0).random((4, 4, 3)), format="png")
    return buf.getvalue()


def _uv_seam_mesh(V: np.ndarray, F: np.ndarray, axis: int = 0):
    """Split at the median of ``axis`` like a UV seam; UVs differ between the copies."""
    side = V[F].mean(axis=1)[:, axis] > np.median(V[:, axis])
    Vs, Fs = split_along(V, F, side)
    uv = Vs[:, :2].copy()
    uv[len(V):, 0] += 1.0  # the copies sit in another UV chart
    return Vs, Fs, uv.astype(np.float32)


def make_gltf(path: Path, meshes: list[dict], *, buffers: str = "glb", interleave: bool = False,
              image_in_buffer: bool = True, translation=(0.0, 0.0, 0.0),
              rotation=(0.0, 0.0, 0.0, 1.0), scale=(1.0, 1.0, 1.0)) -> Path:
    """Write a textured glTF with pygltflib.

    meshes: [{"V", "F", "uv" (opt.), "name"}]. buffers: "glb" (binary chunk), "data"
    (data URI) or "file" (``<stem>.bin`` beside the .gltf). interleave: POSITION, NORMAL
    and TEXCOORD_0 of the first mesh interleaved in one strided view (byteStride 32).
    Node 0 carries the given TRS transform; every mesh gets a node.
    """
    blob = bytearray()
    g = pygltflib.GLTF2(asset=pygltflib.Asset(version="2.0", generator="meshmark tests"))
    g.extras = {"note": "kept"}
    g.extensionsUsed = ["KHR_materials_unlit"]

    def view(data: bytes, target=None, stride=None) -> int:
        while len(blob) % 4:
            blob.append(0)
        g.bufferViews.append(pygltflib.BufferView(buffer=0, byteOffset=len(blob),
                                                  byteLength=len(data), target=target,
                                                  byteStride=stride))
        blob.extend(data)
        return len(g.bufferViews) - 1

    def accessor(bv: int, ctype: int, count: int, kind: str, offset: int = 0, **kw) -> int:
        g.accessors.append(pygltflib.Accessor(bufferView=bv, byteOffset=offset,
                                              componentType=ctype, count=count, type=kind, **kw))
        return len(g.accessors) - 1

    png = _png_bytes()
    if image_in_buffer or buffers != "file":
        g.images.append(pygltflib.Image(bufferView=view(png), mimeType="image/png"))
    else:
        (path.parent / "tex.png").write_bytes(png)
        g.images.append(pygltflib.Image(uri="tex.png"))
    g.samplers.append(pygltflib.Sampler())
    g.textures.append(pygltflib.Texture(sampler=0, source=0))
    g.materials.append(pygltflib.Material(
        name="skin", pbrMetallicRoughness=pygltflib.PbrMetallicRoughness(
            baseColorTexture=pygltflib.TextureInfo(index=0), metallicFactor=0.25),
        extensions={"KHR_materials_unlit": {}}))
    for mi, m in enumerate(meshes):
        V = np.asarray(m["V"], np.float32)
        F = np.asarray(m["F"], np.uint32 if len(V) > 65535 else np.uint16)
        uv = np.asarray(m.get("uv", V[:, :2]), np.float32)
        Vd = np.asarray(m["V"], np.float64)
        N = meshmark.mesh.vertex_normals(Vd, np.asarray(m["F"])).astype(np.float32)
        ct = 5125 if F.dtype == np.uint32 else 5123
        pmin, pmax = V.min(0).tolist(), V.max(0).tolist()
        if interleave and mi == 0:
            rec = np.zeros(len(V), dtype=[("p", "<f4", 3), ("n", "<f4", 3), ("t", "<f4", 2)])
            rec["p"], rec["n"], rec["t"] = V, N, uv
            bv = view(rec.tobytes(), 34962, 32)
            pos = accessor(bv, 5126, len(V), "VEC3", 0, min=pmin, max=pmax)
            nor = accessor(bv, 5126, len(V), "VEC3", 12)
            tex = accessor(bv, 5126, len(V), "VEC2", 24)
        else:
            pos = accessor(view(V.tobytes(), 34962), 5126, len(V), "VEC3", min=pmin, max=pmax)
            nor = accessor(view(N.tobytes(), 34962), 5126, len(V), "VEC3")
            tex = accessor(view(uv.tobytes(), 34962), 5126, len(V), "VEC2")
        ind = accessor(view(F.ravel().tobytes(), 34963), ct, F.size, "SCALAR")
        g.meshes.append(pygltflib.Mesh(name=m.get("name"), primitives=[pygltflib.Primitive(
            attributes=pygltflib.Attributes(POSITION=pos, NORMAL=nor, TEXCOORD_0=tex),
            indices=ind, material=0)]))
        node = pygltflib.Node(mesh=mi, name=f"node{mi}")
        if mi == 0:
            node.translation, node.rotation, node.scale = (list(translation), list(rotation),
                                                           list(scale))
        g.nodes.append(node)
    g.scenes.append(pygltflib.Scene(nodes=list(range(len(meshes)))))
    g.scene = 0
    while len(blob) % 4:
        blob.append(0)
    if buffers == "glb":
        g.buffers.append(pygltflib.Buffer(byteLength=len(blob)))
        g.set_binary_blob(bytes(blob))
        g.save_binary(str(path))
    else:
        if buffers == "data":
            uri = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
        else:
            uri = path.stem + ".bin"
            (path.parent / uri).write_bytes(bytes(blob))
        g.buffers.append(pygltflib.Buffer(byteLength=len(blob), uri=uri))
        path.write_text(g.gltf_to_json())
    return path


def _glb_chunks(raw: bytes) -> tuple[dict, bytes]:
    n = struct.unpack_from("<I", raw, 12)[0]
    doc = json.loads(raw[20:20 + n])
    m = struct.unpack_from("<I", raw, 20 + n)[0]
    return doc, raw[28 + n:28 + n + m]


def _position_byte_mask(doc: dict, length: int) -> np.ndarray:
    """(length,) bool: the BIN bytes that hold POSITION data."""
    mask = np.zeros(length, bool)
    for mesh in doc["meshes"]:
        for prim in mesh["primitives"]:
            a = doc["accessors"][prim["attributes"]["POSITION"]]
            bv = doc["bufferViews"][a["bufferView"]]
            stride = bv.get("byteStride", 12)
            start = bv.get("byteOffset", 0) + a.get("byteOffset", 0)
            for i in range(a["count"]):
                mask[start + i * stride:start + i * stride + 12] = True
    return mask


def _without_position_bounds(doc: dict) -> dict:
    doc = json.loads(json.dumps(doc))
    for mesh in doc["meshes"]:
        for prim in mesh["primitives"]:
            a = doc["accessors"][prim["attributes"]["POSITION"]]
            a.pop("min", None), a.pop("max", None)
    return doc


@pytest.fixture(scope="module")
def seam_grid():
    V, F = grid_mesh(24)
    return _uv_seam_mesh(V, F)


def test_glb_round_trip_changes_only_positions(tmp_path, seam_grid):
    Vs, Fs, uv = seam_grid
    src = make_gltf(tmp_path / "in.glb", [{"V": Vs, "F": Fs, "uv": uv, "name": "grid"}],
                    translation=(1, 2, 3), rotation=(0, 0.3826834, 0, 0.9238795))
    scene = read_gltf(src)
    assert scene.kind == "glb" and len(scene.primitives) == 1
    prim = scene.primitives[0]
    assert np.array_equal(prim.V, Vs.astype(np.float32).astype(np.float64))  # local frame
    assert np.array_equal(prim.F, Fs)
    V_new = prim.V + 1e-3 * np.sin(7 * prim.V)
    out = write_gltf_like(scene, {prim.id: V_new}, tmp_path / "out.glb")
    raw_in, raw_out = src.read_bytes(), out.read_bytes()
    doc_in, bin_in = _glb_chunks(raw_in)
    doc_out, bin_out = _glb_chunks(raw_out)
    assert len(bin_in) == len(bin_out)
    mask = _position_byte_mask(doc_in, len(bin_in))
    a_in, a_out = np.frombuffer(bin_in, np.uint8), np.frombuffer(bin_out, np.uint8)
    assert np.array_equal(a_in[~mask], a_out[~mask])     # UVs, normals, indices, texture
    assert not np.array_equal(a_in[mask], a_out[mask])
    assert _without_position_bounds(doc_in) == _without_position_bounds(doc_out)
    back = read_gltf(out)
    assert np.array_equal(back.primitives[0].V, V_new.astype(np.float32).astype(np.float64))
    acc = doc_out["accessors"][doc_out["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    assert np.allclose(acc["min"], back.primitives[0].V.min(0), rtol=0, atol=0)
    assert np.allclose(acc["max"], back.primitives[0].V.max(0), rtol=0, atol=0)
    # pygltflib (another reader) sees the same document
    g = pygltflib.GLTF2.load(str(out))
    assert g.materials[0].pbrMetallicRoughness.metallicFactor == 0.25
    assert g.nodes[0].translation == [1, 2, 3] and g.extras == {"note": "kept"}
    # no overwrite without force; with force it works
    with pytest.raises(FileError, match="exists"):  # the one writer's check
        write_gltf_like(scene, {prim.id: V_new}, out)
    write_gltf_like(scene, {prim.id: V_new}, out, force=True)
    with pytest.raises(MeshError, match="glb"):
        write_gltf_like(scene, {prim.id: V_new}, tmp_path / "out.gltf")


@pytest.mark.parametrize("buffers", ["file", "data"])
def test_gltf_text_round_trip_with_side_files_and_data_uris(tmp_path, seam_grid, buffers):
    Vs, Fs, uv = seam_grid
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    src = make_gltf(tmp_path / "a" / "in.gltf", [{"V": Vs, "F": Fs, "uv": uv}],
                    buffers=buffers, interleave=True, image_in_buffer=False)
    scene = read_gltf(src)
    prim = scene.primitives[0]
    assert np.array_equal(prim.V, Vs.astype(np.float32))  # read through byteStride 32
    V_new = prim.V * 1.001
    out = write_gltf_like(scene, {prim.id: V_new}, tmp_path / "b" / "out.gltf")
    doc_in, doc_out = json.loads(src.read_text()), json.loads(out.read_text())
    buf_in, buf_out = doc_in["buffers"][0].pop("uri"), doc_out["buffers"][0].pop("uri")
    assert _without_position_bounds(doc_in) == _without_position_bounds(doc_out)
    if buffers == "file":
        assert buf_out == "out.bin" and (tmp_path / "b" / "out.bin").exists()
        assert (tmp_path / "b" / "tex.png").read_bytes() == (tmp_path / "a" / "tex.png") \
            .read_bytes()                                           # copied side file
        old = (tmp_path / "a" / buf_in).read_bytes()
        new = (tmp_path / "b" / buf_out).read_bytes()
    else:
        assert buf_out.startswith("data:application/octet-stream;base64,")
        old = base64.b64decode(buf_in.split(",", 1)[1])
        new = base64.b64decode(buf_out.split(",", 1)[1])
    mask = _position_byte_mask(doc_in, len(old))
    assert np.array_equal(np.frombuffer(old, np.uint8)[~mask], np.frombuffer(new, np.uint8)[~mask])
    back = read_gltf(out).primitives[0]
    assert np.array_equal(back.V, V_new.astype(np.float32))
    # the input is untouched
    assert read_gltf(src).primitives[0].V.tobytes() == prim.V.tobytes()


def test_node_transforms_are_applied_only_by_load_gltf_mesh(tmp_path):
    V, F = grid_mesh(10)
    q = np.array([0.0, 0.0, np.sin(np.pi / 8), np.cos(np.pi / 8)])  # 45° about z
    src = make_gltf(tmp_path / "t.glb", [{"V": V, "F": F}], translation=(1, 0, 0),
                    rotation=tuple(q), scale=(2, 2, 2))
    local = read_gltf(src).primitives[0].V
    W, FW = load_gltf_mesh(src)
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    assert np.allclose(W, 2 * local @ R.T + [1, 0, 0], atol=1e-6)
    assert np.array_equal(FW, F)
    # a mirroring node flips the winding back, so normals keep pointing outwards
    src2 = make_gltf(tmp_path / "m.glb", [{"V": V, "F": F}], scale=(-1, 1, 1))
    _, F2 = load_gltf_mesh(src2)
    assert np.array_equal(F2, F[:, [0, 2, 1]])


def _doc_glb(tmp_path: Path, edit) -> Path:
    """A small valid GLB whose JSON is changed by ``edit(doc)`` (hostile variants)."""
    V, F = grid_mesh(5)
    src = make_gltf(tmp_path / "base.glb", [{"V": V, "F": F}])
    doc, blob = _glb_chunks(src.read_bytes())
    edit(doc)
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(blob),
                                                                       0x004E4942) + blob
    out = tmp_path / "bad.glb"
    out.write_bytes(b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body)
    return out


def _set(path_fn, value):
    def edit(doc):
        obj, key = path_fn(doc)
        obj[key] = value
    return edit


@pytest.mark.parametrize("edit, message", [
    (_set(lambda d: (d["accessors"][0], "count"), 10 ** 12), "needs"),
    (_set(lambda d: (d["bufferViews"][1], "byteLength"), 10 ** 9), "past the end"),
    (_set(lambda d: (d["buffers"][0], "uri"), "../secret.bin"), "leaves the file's folder"),
    (_set(lambda d: (d["buffers"][0], "uri"), "/etc/passwd"), "absolute"),
    (_set(lambda d: (d["buffers"][0], "uri"), "https://example.com/x.bin"), "scheme"),
    (_set(lambda d: (d["buffers"][0], "uri"), "file:///etc/passwd"), "scheme"),
    (_set(lambda d: (d, "extensionsRequired"), ["KHR_draco_mesh_compression"]), "Draco"),
    (_set(lambda d: (d["accessors"][0], "componentType"), 9999), "componentType"),
    (_set(lambda d: (d["nodes"][0], "children"), [0]), "reached twice"),
    (_set(lambda d: (d["accessors"][3], "componentType"), 5126), "indices"),
])
def test_hostile_files_are_refused_with_one_line(tmp_path, edit, message):
    (tmp_path / "secret.bin").write_bytes(b"\0" * 64)
    sub = tmp_path / "sub"
    sub.mkdir()
    bad = _doc_glb(sub, edit)
    with pytest.raises(MeshError, match=message) as info:
        read_gltf(bad)
    assert "\n" not in str(info.value)


def test_truncated_glb_oversized_file_and_fifo_are_refused(tmp_path, monkeypatch):
    V, F = grid_mesh(5)
    src = make_gltf(tmp_path / "g.glb", [{"V": V, "F": F}])
    cut = tmp_path / "cut.glb"
    cut.write_bytes(src.read_bytes()[:-40])
    with pytest.raises(MeshError, match="truncated|header says"):
        read_gltf(cut)
    monkeypatch.setattr(gltf_container, "MAX_FILE_BYTES", 100)
    with pytest.raises(MeshError, match="limit"):
        read_gltf(src)
    monkeypatch.undo()
    import os

    fifo = tmp_path / "pipe.glb"
    os.mkfifo(fifo)
    with pytest.raises(MeshError, match="regular file"):
        read_gltf(fifo)


def test_sparse_unindexed_strip_and_quantised_accessors_are_read(tmp_path):
    V, F = grid_mesh(4)
    src = make_gltf(tmp_path / "s.gltf", [{"V": V, "F": F}], buffers="data")
    doc = json.loads(src.read_text())
    blob = bytearray(base64.b64decode(doc["buffers"][0]["uri"].split(",", 1)[1]))

    def add_view(data: bytes) -> int:
        while len(blob) % 4:
            blob.append(0)
        doc["bufferViews"].append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)})
        blob.extend(data)
        return len(doc["bufferViews"]) - 1

    # sparse: vertices 2 and 5 of the position accessor replaced
    pos = doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
    doc["accessors"][pos]["sparse"] = {
        "count": 2, "indices": {"bufferView": add_view(np.array([2, 5], "<u2").tobytes()),
                                "componentType": 5123},
        "values": {"bufferView": add_view(np.array([[9, 9, 9], [8, 8, 8]], "<f4").tobytes())}}
    # a second mesh: unindexed TRIANGLE_STRIP with normalised int16 positions
    q = np.array([[0, 0, 0], [32767, 0, 0], [0, 32767, 0], [32767, 32767, 0]], "<i2")
    doc["accessors"].append({"bufferView": add_view(q.tobytes()), "componentType": 5122,
                             "normalized": True, "count": 4, "type": "VEC3",
                             "min": [0, 0, 0], "max": [1, 1, 0]})
    doc["meshes"].append({"primitives": [{"attributes": {"POSITION": len(doc["accessors"]) - 1},
                                          "mode": 5}]})
    doc["buffers"][0] = {"byteLength": len(blob), "uri": "data:application/octet-stream;base64,"
                         + base64.b64encode(blob).decode()}
    src.write_text(json.dumps(doc))
    scene = read_gltf(src)
    p0 = scene.primitive((0, 0))
    assert np.array_equal(p0.V[[2, 5]], [[9, 9, 9], [8, 8, 8]])
    assert np.allclose(np.delete(p0.V, [2, 5], 0), np.delete(V, [2, 5], 0).astype(np.float32))
    p1 = scene.primitive((1, 0))
    assert np.allclose(p1.V, [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    assert np.array_equal(p1.F, [[0, 1, 2], [1, 3, 2]])  # strip: odd triangles flipped
    with pytest.raises(MeshError, match="sparse"):
        write_gltf_like(scene, {(0, 0): p0.V}, tmp_path / "o.gltf")
    # quantised positions are written back on their integer grid
    out = write_gltf_like(scene, {(1, 0): p1.V * 0.5}, tmp_path / "q.gltf")
    assert np.allclose(read_gltf(out).primitive((1, 0)).V, p1.V * 0.5, atol=1 / 32767)


def test_embed_gltf_marks_mesh_by_mesh_and_verifies(tmp_path, cow):
    Vc, Fc, uvc = _uv_seam_mesh(*cow)
    Vg, Fg, uvg = _uv_seam_mesh(*grid_mesh(40), axis=1)
    src = make_gltf(tmp_path / "scene.glb", [{"V": Vc, "F": Fc, "uv": uvc, "name": "cow"},
                                             {"V": Vg, "F": Fg, "uv": uvg, "name": "grid"}],
                    translation=(5, 0, 0))
    scene = read_gltf(src)
    keys = gltf_key_paths(scene, tmp_path / "key.json")
    assert [p.name for p in keys.values()] == ["key.cow.json", "key.grid.json"]
    out = tmp_path / "marked.glb"
    info = embed_gltf(src, out, tmp_path / "key.json", seed=11)
    assert [m["name"] for m in info["meshes"]] == ["cow", "grid"] and not info["skipped"]
    assert all(p.exists() for p in keys.values())
    marked = read_gltf(out)
    for mi in range(2):
        V0, F0, _, _ = scene.mesh_group(mi)
        V1, _, _, _ = marked.mesh_group(mi)
        assert not np.array_equal(V0, V1)
        # no crack: vertices coincident in the original still coincide
        _, _, rep = weld(V0, F0)
        first = np.unique(rep, return_index=True)[1]
        assert np.array_equal(V1, V1[first][rep])
    # everything but positions is unchanged
    doc_in, _ = _glb_chunks(src.read_bytes())
    doc_out, _ = _glb_chunks(out.read_bytes())
    assert _without_position_bounds(doc_in) == _without_position_bounds(doc_out)
    res = verify_gltf(src, out, tmp_path / "key.json")
    assert set(res) == {"cow", "grid"} and all(r.present for r in res.values())
    assert all(r.bit_errors == 0 for r in res.values())
    clean = verify_gltf(src, src, tmp_path / "key.json")
    assert not any(r.present for r in clean.values())
    with pytest.raises(meshmark.MeshmarkError, match="exists"):
        embed_gltf(src, out, tmp_path / "key.json", seed=11)


def test_glb_suspect_made_from_a_marked_obj_verifies(tmp_path, cow):
    V0, F0 = cow
    V_marked, key = meshmark.embed(V0, F0, seed=5)
    # the marked OBJ exported to glTF the way a DCC tool does it: seams split, a node
    # transform on top (float32 storage of the positions comes with the format)
    Vs, Fs, uv = _uv_seam_mesh(V_marked, F0)
    glb = make_gltf(tmp_path / "suspect.glb", [{"V": Vs, "F": Fs, "uv": uv}],
                    translation=(0.3, -2, 1), rotation=(0, 0.258819, 0, 0.9659258),
                    scale=(1.5, 1.5, 1.5))
    Vw, Fw = load_gltf_mesh(glb, weld=True)
    assert len(Vw) == len(V0)
    res = meshmark.verify(V0, F0, Vw, Fw, key)
    assert res.present and res.bit_errors == 0
    Vraw, Fraw = load_gltf_mesh(glb)           # unwelded: seam copies kept
    assert len(Vraw) > len(V0)
    assert meshmark.verify(V0, F0, Vraw, Fraw, key).present


def test_split_cow_helper_matches(cow):
    Vs, Fs = split_cow(cow)
    assert len(weld(Vs, Fs)[0]) == len(cow[0])


def obj_with_uv_seams(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A textured OBJ as a glTF exporter sees it: one vertex per (position, UV) pair."""
    v, vt, corners = [], [], []
    for line in path.read_text().splitlines():
        t = line.split()
        if t and t[0] == "v":
            v.append([float(x) for x in t[1:4]])
        elif t and t[0] == "vt":
            vt.append([float(x) for x in t[1:3]])
        elif t and t[0] == "f":
            corners.append([[int(y) - 1 for y in c.split("/")[:2]] for c in t[1:4]])
    c = np.array(corners).reshape(-1, 2)
    pairs, inv = np.unique(c, axis=0, return_inverse=True)
    return (np.array(v)[pairs[:, 0]], inv.reshape(-1, 3).astype(np.int64),
            np.array(vt, np.float32)[pairs[:, 1]])


def test_real_textured_model_is_marked_without_cracks(tmp_path):
    from .conftest import shared_mesh

    V, F, uv = obj_with_uv_seams(shared_mesh("spot.obj"))
    assert len(V) == 3225                       # 2,930 positions split at the UV seams
    src = make_gltf(tmp_path / "spot.glb", [{"V": V, "F": F, "uv": uv, "name": "spot"}])
    info = embed_gltf(src, tmp_path / "marked.glb", tmp_path / "key.json", seed=9)
    assert info["meshes"][0]["welded_vertices"] == 2930
    V0 = read_gltf(src).primitives[0].V
    V1 = read_gltf(tmp_path / "marked.glb").primitives[0].V
    _, _, rep = weld(V0, F)
    first = np.unique(rep, return_index=True)[1]
    assert np.array_equal(V1, V1[first][rep])   # seam copies still coincide exactly
    # marking the split mesh directly would have opened the seams
    V_naive, _ = meshmark.embed(V0, F, seed=9)
    assert np.abs(V_naive - V_naive[first][rep]).max() > 1e-4 * np.ptp(V0, axis=0).max()
    res = verify_gltf(src, tmp_path / "marked.glb", tmp_path / "key.json")
    assert res["spot"].present and res["spot"].bit_errors == 0
    # the suspect as another tool re-exported it: different structure, own transform
    # (mesh 0 is now another mesh, so the whole scene is registered onto the original)
    moved = make_gltf(tmp_path / "moved.glb", [{"V": V1[:3], "F": [[0, 1, 2]], "name": "tiny"},
                                               {"V": V1, "F": F, "uv": uv, "name": "x"}],
                      translation=(0, 3, 0), rotation=(0.3826834, 0, 0, 0.9238795))
    res2 = verify_gltf(src, moved, tmp_path / "key.json")
    assert res2["spot"].present
    # a suspect given as arrays (another format, loaded by the caller)
    Vw, Fw = load_gltf_mesh(tmp_path / "marked.glb", weld=True)
    assert verify_gltf(src, (Vw, Fw), tmp_path / "key.json")["spot"].present


def test_randomly_corrupted_documents_fail_with_mesh_error_only(tmp_path):
    """Structured fuzzing: any field replaced by junk gives MeshError or a valid read."""
    V, F = grid_mesh(4)
    src = make_gltf(tmp_path / "f.glb", [{"V": V, "F": F}])
    doc0, blob = _glb_chunks(src.read_bytes())
    junk = [None, -1, 0, 2 ** 40, 1.5, "x", "../../etc/passwd", [], {}, [1, 2], True]
    rng = np.random.default_rng(0)

    def slots(obj, out, where=()):
        if isinstance(obj, dict):
            for k, v in obj.items():
                out.append(where + (k,))
                slots(v, out, where + (k,))
        elif isinstance(obj, list):
            for i, v in enumerate(obj):
                out.append(where + (i,))
                slots(v, out, where + (i,))
        return out

    places = slots(doc0, [])
    for trial in range(150):
        doc = json.loads(json.dumps(doc0))
        for _ in range(1 + trial % 3):
            where = places[rng.integers(len(places))]
            obj = doc
            try:
                for k in where[:-1]:
                    obj = obj[k]
                obj[where[-1]] = junk[rng.integers(len(junk))]
            except (KeyError, IndexError, TypeError):
                pass
        js = json.dumps(doc).encode()
        js += b" " * (-len(js) % 4)
        body = (struct.pack("<II", len(js), 0x4E4F534A) + js
                + struct.pack("<II", len(blob), 0x004E4942) + blob)
        bad = tmp_path / "bad.glb"
        bad.write_bytes(b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body)
        try:
            scene = read_gltf(bad)
            for p in scene.primitives:
                assert p.V.shape[1] == 3 and p.F.shape[1] == 3
        except MeshError as exc:
            assert "\n" not in str(exc)


def test_loader_table_reads_a_scene_welded_and_refuses_to_write_one(tmp_path, seam_grid):
    from meshmark import formats

    V, F, uv = seam_grid
    src = make_gltf(tmp_path / "s.glb", [{"V": V, "F": F, "uv": uv}], translation=(1, 2, 3))
    loaded = formats.load_mesh(src)
    Vw, Fw = load_gltf_mesh(src, weld=True)
    assert np.array_equal(loaded.V, Vw) and np.array_equal(loaded.F, Fw)
    assert len(loaded.V) < len(V) and formats.is_scene(src) and not loaded.patchable
    with pytest.raises(MeshError, match="marked copy"):
        formats.mesh_writer(Vw, Fw, tmp_path / "x.glb")


def test_side_file_folders_are_created_and_removed_on_failure(tmp_path):
    from meshmark.files import FileSet

    with FileSet() as files:
        files.add_bytes(tmp_path / "a" / "b" / "t.png", b"png", make_folders=True)
        # not committed: the file and the folders it created are gone
    assert not (tmp_path / "a").exists()
    with FileSet() as files:
        files.add_bytes(tmp_path / "a" / "b" / "t.png", b"png", make_folders=True)
        files.commit()
    assert (tmp_path / "a" / "b" / "t.png").read_bytes() == b"png"


def test_cli_embeds_and_verifies_a_glb_with_preview_and_report(tmp_path, cow, capsys):
    from meshlab_filters.cli import main

    V, F, uv = _uv_seam_mesh(*cow)
    src = make_gltf(tmp_path / "cow.glb", [{"V": V, "F": F, "uv": uv, "name": "cow"}])
    out, key = tmp_path / "marked.glb", tmp_path / "k.json"
    capsys.readouterr()
    assert main(["embed", str(src), str(out), "--key", str(key), "--seed", "4",
                 "--preview", str(tmp_path / "p.png"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["meshes"][0]["key"] == str(key) and not doc["skipped"]
    assert 0 < doc["distortion"]["mrms_percent"] < 0.1 and 0 < doc["distortion"]["msdm2"] < 1
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = tmp_path / "r.html"
    assert main(["verify", str(src), str(out), "--key", str(key), "--report", str(report),
                 "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["present"] and doc["meshes"]["cow"]["bit_errors"] == 0
    assert doc["reports"] == {"cow": str(report)} and "IS present" in report.read_text()
    # the exit code is still the verdict; an existing report needs --force
    assert main(["verify", str(src), str(src), "--key", str(key), "--report", str(report),
                 "--force"]) == 1
    assert "was NOT found" in report.read_text()


def test_cli_verifies_a_glb_suspect_of_an_obj_original(tmp_path, capsys):
    from meshlab_filters.cli import main
    from meshlab_filters.io import load_mesh

    from .conftest import shared_mesh

    src = shared_mesh("cow.obj")
    marked, key = tmp_path / "m.obj", tmp_path / "k.json"
    assert main(["embed", str(src), str(marked), "--key", str(key), "--seed", "2",
                 "--quiet"]) == 0
    m = load_mesh(marked)
    Vs, Fs, uv = _uv_seam_mesh(m.V, m.F)
    glb = make_gltf(tmp_path / "s.glb", [{"V": Vs, "F": Fs, "uv": uv}],
                    translation=(0.3, -2, 1), scale=(2, 2, 2))
    report = tmp_path / "r.html"
    capsys.readouterr()
    assert main(["verify", str(src), str(glb), "--key", str(key), "--report",
                 str(report)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("watermark PRESENT") and lines[1] == f"report: {report}"
    assert report.stat().st_size > 10_000
