import json

import numpy as np
import pytest

import meshmark
from meshmark import Key, KeyFormatError


@pytest.fixture(scope="module")
def key(grid):
    V, F = grid
    _, key = meshmark.embed(V, F, seed=3, patch_size=200)
    return key


def test_key_round_trips_through_json(key):
    back = Key.from_json(key.to_json())
    assert back.scheme == key.scheme and back.seed == key.seed
    np.testing.assert_array_equal(back.labels, key.labels)
    np.testing.assert_array_equal(back.watermark, key.watermark)
    np.testing.assert_allclose(back.band_checksum, key.band_checksum, atol=1e-12)
    assert back.to_json() == key.to_json()


def test_hand_edited_key_is_rejected_by_digest(key):
    doc = json.loads(key.to_json())
    doc["alpha"] = doc["alpha"] * 2
    with pytest.raises(KeyFormatError, match="digest"):
        Key.from_json(json.dumps(doc))


@pytest.mark.parametrize("text", ["", "{", "[1, 2]", '{"format": "other"}', "null"])
def test_garbage_key_text_gives_key_format_error(text):
    with pytest.raises(KeyFormatError):
        Key.from_json(text)


def _resigned(doc):
    from meshmark.key import _digest

    body = {k: v for k, v in doc.items() if k != "digest"}
    doc["digest"] = _digest(body)
    return json.dumps(doc)


@pytest.mark.parametrize("field, value, match", [
    ("scheme", "rot13", "scheme"),
    ("bits", "32", "bits"),
    ("watermark", "10x", "watermark"),
    ("alpha", -1.0, "alpha"),
    ("patch_size", 2, "patch_size"),
    ("band_checksum", [1.0], "band_checksum"),
    ("version", 99, "version"),
    ("tangent", -1.0, "tangent"),
    ("tangent", "1", "tangent"),
    ("labels", {"encoding": "zlib+base64:int32le", "count": 3, "data": "!!"}, "labels"),
])
def test_each_malformed_field_is_named_in_the_error(key, field, value, match):
    doc = json.loads(key.to_json())
    doc[field] = value
    with pytest.raises(KeyFormatError, match=match):
        Key.from_json(_resigned(doc))


def test_missing_field_is_reported(key):
    doc = json.loads(key.to_json())
    del doc["seed"]
    with pytest.raises(KeyFormatError, match="seed"):
        Key.from_json(_resigned(doc))


def test_key_save_is_atomic_and_refuses_to_overwrite(key, tmp_path):
    path = tmp_path / "k.json"
    key.save(path)
    with pytest.raises(meshmark.MeshmarkError, match="exists"):
        key.save(path)
    key.save(path, force=True)
    assert Key.load(path).to_json() == key.to_json()
    assert [p.name for p in tmp_path.iterdir()] == ["k.json"]


def test_loading_missing_or_empty_key_file_is_a_clear_error(tmp_path):
    with pytest.raises(KeyFormatError, match="does not exist"):
        Key.load(tmp_path / "none.json")
    (tmp_path / "empty.json").write_text("")
    with pytest.raises(KeyFormatError, match="empty"):
        Key.load(tmp_path / "empty.json")


def test_key_without_a_tangent_field_reads_as_a_purely_normal_mark(cow):
    V, F = cow
    V_w, key = meshmark.embed(V, F, seed=5, tangent=0.0)
    doc = json.loads(key.to_json())
    del doc["tangent"]  # a key written before the field existed
    old = Key.from_json(_resigned(doc))
    assert old.tangent == 0.0
    assert meshmark.verify(V, F, V_w, F, old).correlation == 1.0


def test_tangent_gain_on_an_xyz_scheme_key_is_rejected(cow):
    V, F = cow
    _, key = meshmark.embed(V, F, seed=5, scheme="paper")
    doc = json.loads(key.to_json())
    doc["tangent"] = 1.0
    with pytest.raises(KeyFormatError, match="tangent"):
        Key.from_json(_resigned(doc))
