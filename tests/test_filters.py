"""pymeshlab-style filters: MeshSet <-> arrays, embedding into a new layer, verification."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pymeshlab
import pytest

import meshmark
import meshmark.report
from meshlab_filters.filters import (
    arrays_to_mesh,
    embed_watermark,
    mesh_to_arrays,
    verify_watermark,
)
from meshlab_filters.io import load_mesh
from meshmark.errors import KeyFormatError, MeshError, MeshmarkError, PayloadError

MESHES = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"


@pytest.fixture(scope="module")
def cow_path() -> Path:
    path = MESHES / "cow.obj"
    if not path.exists():
        pytest.skip(f"shared mesh {path} is not available")
    return path


def cow_set(path: Path) -> pymeshlab.MeshSet:
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(path))
    return ms


@pytest.fixture(scope="module")
def embedded(cow_path: Path, tmp_path_factory: pytest.TempPathFactory
             ) -> tuple[pymeshlab.MeshSet, dict, Path, np.ndarray]:
    """The cow watermarked once (embedding is the slow part): (ms, info, key, V before)."""
    key = tmp_path_factory.mktemp("keys") / "cow.key.json"
    ms = cow_set(cow_path)
    V_before = ms.current_mesh().vertex_matrix().copy()
    info = embed_watermark(ms, key_path=key, seed=11)
    return ms, info, key, V_before


def test_arrays_round_trip_through_a_pymeshlab_mesh_exactly(cow_path: Path) -> None:
    loaded = load_mesh(cow_path)
    V, F = mesh_to_arrays(arrays_to_mesh(loaded.V, loaded.F))
    assert V.dtype == np.float64 and F.dtype == np.int64
    assert np.array_equal(V, loaded.V) and np.array_equal(F, loaded.F)


def test_mesh_to_arrays_keeps_unreferenced_vertices() -> None:
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [7, 7, 7.0]])
    F = np.array([[0, 1, 2]])
    V2, F2 = mesh_to_arrays(arrays_to_mesh(V, F))
    assert np.array_equal(V2, V) and np.array_equal(F2, F)


def test_arrays_to_mesh_copies_colours_from_a_like_mesh() -> None:
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]])
    F = np.array([[0, 1, 2]])
    colours = np.array([[1, 0, 0, 1], [0, 1, 0, 1], [0, 0, 1, 1.0]])
    like = pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32),
                          v_color_matrix=colours)
    mesh = arrays_to_mesh(V + 1, F, like=like)
    assert mesh.has_vertex_color()
    assert np.allclose(mesh.vertex_color_matrix(), colours, atol=1 / 255)
    assert np.array_equal(mesh.vertex_matrix(), V + 1)


def test_arrays_to_mesh_rejects_out_of_range_faces() -> None:
    with pytest.raises(MeshError, match="out of range"):
        arrays_to_mesh(np.zeros((3, 3)), np.array([[0, 1, 3]]))


def test_embed_adds_a_current_watermarked_layer_and_leaves_the_original(embedded) -> None:
    ms, info, key_path, V_before = embedded
    assert ms.mesh_number() == 2
    assert info["layer_id"] == ms.current_mesh_id() != info["original_id"]
    assert ms.current_mesh().label() == "cow.obj (watermarked)"
    original = ms.mesh(info["original_id"])
    assert np.array_equal(original.vertex_matrix(), V_before)
    V_w = ms.mesh(info["layer_id"]).vertex_matrix()
    assert V_w.shape == V_before.shape and not np.array_equal(V_w, V_before)
    assert np.array_equal(ms.mesh(info["layer_id"]).face_matrix(), original.face_matrix())
    diag = np.linalg.norm(V_before.max(0) - V_before.min(0))
    assert np.abs(V_w - V_before).max() < 0.01 * diag  # invisible: a tiny displacement
    assert {"layer_id", "key_path", "bits", "alpha", "scheme"} <= info.keys()
    assert info["bits"] == 32 and info["scheme"] == "meshmark" and info["alpha"] > 0
    assert Path(info["key_path"]) == key_path and key_path.is_file()
    assert json.loads(key_path.read_text())["seed"] == 11


def test_verify_finds_the_mark_in_the_watermarked_layer_only(embedded) -> None:
    ms, info, key_path, _ = embedded
    hit = verify_watermark(ms, original_id=info["original_id"], suspect_id=info["layer_id"],
                           key_path=key_path)
    assert hit["present"] is True and hit["correlation"] >= 0.8 and hit["bit_errors"] == 0
    assert hit["bits"] == 32 and hit["threshold"] == 0.8
    json.dumps(hit)  # JSON-safe, like pymeshlab's get_* dictionaries
    miss = verify_watermark(ms, original_id=info["original_id"],
                            suspect_id=info["original_id"], key_path=key_path)
    assert miss["present"] is False


def test_verify_survives_a_pymeshlab_smoothing_of_the_layer(embedded) -> None:
    ms, info, key_path, _ = embedded
    ms.set_current_mesh(info["layer_id"])
    attacked = arrays_to_mesh(*mesh_to_arrays(ms.current_mesh()))
    ms.add_mesh(attacked, mesh_name="attacked")
    ms.apply_coord_taubin_smoothing(stepsmoothnum=3)
    res = verify_watermark(ms, original_id=info["original_id"],
                           suspect_id=ms.current_mesh_id(), key_path=key_path)
    ms.delete_current_mesh()
    assert res["present"] is True


def test_embed_refuses_an_existing_key_and_leaves_the_mesh_set_alone(cow_path: Path,
                                                                     tmp_path: Path) -> None:
    key = tmp_path / "key.json"
    key.write_text("keep me")
    ms = cow_set(cow_path)
    with pytest.raises(MeshmarkError, match="exists; use --force"):
        embed_watermark(ms, key_path=key)
    assert ms.mesh_number() == 1 and key.read_text() == "keep me"


def test_embed_with_force_replaces_the_key_and_message_round_trips(cow_path: Path,
                                                                   tmp_path: Path) -> None:
    key = tmp_path / "key.json"
    key.write_text("old")
    ms = cow_set(cow_path)
    info = embed_watermark(ms, key_path=key, message="ACME", force=True)
    assert info["message"] == "ACME"
    assert meshmark.Key.load(key).message == "ACME"
    res = verify_watermark(ms, original_id=0, suspect_id=info["layer_id"], key_path=key)
    assert res["present"] and res["message"] == "ACME"


def test_embed_into_a_missing_folder_fails_before_any_work(cow_path: Path,
                                                           tmp_path: Path) -> None:
    ms = cow_set(cow_path)
    with pytest.raises(MeshmarkError, match="does not exist"):
        embed_watermark(ms, key_path=tmp_path / "nope" / "k.json")
    assert ms.mesh_number() == 1


def test_embed_on_an_empty_mesh_set_is_a_mesh_error(tmp_path: Path) -> None:
    with pytest.raises(MeshError, match="empty"):
        embed_watermark(pymeshlab.MeshSet(), key_path=tmp_path / "k.json")
    assert not (tmp_path / "k.json").exists()


def test_verify_reports_missing_key_and_unknown_layer(embedded, tmp_path: Path) -> None:
    ms, info, key_path, _ = embedded
    with pytest.raises(KeyFormatError, match="does not exist"):
        verify_watermark(ms, original_id=0, suspect_id=info["layer_id"],
                         key_path=tmp_path / "missing.json")
    with pytest.raises(MeshError, match="no mesh with id 99"):
        verify_watermark(ms, original_id=0, suspect_id=99, key_path=key_path)


def test_verify_writes_the_report_when_asked(embedded, tmp_path: Path) -> None:
    ms, info, key_path, _ = embedded
    report = tmp_path / "r.html"
    hit = verify_watermark(ms, original_id=info["original_id"], suspect_id=info["layer_id"],
                           key_path=key_path, report_path=report)
    assert hit["present"] and hit["report"] == str(report)
    html = report.read_text(encoding="utf-8")
    assert "IS present" in html and meshmark.report.file_sha256(key_path) in html
    with pytest.raises(MeshmarkError, match="exists"):  # checked before verifying
        verify_watermark(ms, original_id=info["original_id"], suspect_id=info["layer_id"],
                         key_path=key_path, report_path=report)


def test_embed_watermark_all_layers_one_key_each_all_or_nothing(tmp_path: Path) -> None:
    from meshlab_filters.filters import embed_watermark_all_layers

    from .conftest import grid_mesh

    ms = pymeshlab.MeshSet()
    for n, label in ((30, "dome.obj"), (20, "wave.ply")):
        V, F = grid_mesh(n, seed=n)
        ms.add_mesh(arrays_to_mesh(V, F), mesh_name=label)
    fast = dict(patch_size=100, bits=16)
    # all or nothing: a foreign key file for the second layer stops it before any work
    (tmp_path / "wave.key.json").write_text("{}")
    with pytest.raises(MeshmarkError, match="exists"):
        embed_watermark_all_layers(ms, key_dir=tmp_path, seed=3, **fast)
    assert ms.mesh_number() == 2 and not (tmp_path / "dome.key.json").exists()
    # the second layer (400 vertices) is too small for 60 bits at band 0.1 (an explicit
    # band is never widened), the first (900) is not:
    # it fails after the first is marked, and still nothing is written or added
    with pytest.raises(PayloadError):
        embed_watermark_all_layers(ms, key_dir=tmp_path, seed=3, force=True,
                                   patch_size=100, bits=60, band=0.1)
    assert ms.mesh_number() == 2 and not (tmp_path / "dome.key.json").exists()
    assert (tmp_path / "wave.key.json").read_text() == "{}"

    infos = embed_watermark_all_layers(ms, key_dir=tmp_path, seed=3, force=True, **fast)
    assert [Path(i["key_path"]).name for i in infos] == ["dome.key.json", "wave.key.json"]
    assert [i["original_id"] for i in infos] == [0, 1] and ms.mesh_number() == 4
    assert infos[0]["seed"] != infos[1]["seed"]
    for info in infos:  # each layer carries its own key's mark, not the other's
        res = verify_watermark(ms, original_id=info["original_id"],
                               suspect_id=info["layer_id"], key_path=info["key_path"])
        assert res["present"], res
        assert ms.mesh(info["layer_id"]).label().endswith("(watermarked)")
