"""The ``meshmark`` command end to end: every shared mesh, and every kind of bad input."""

from __future__ import annotations

import json

import pytest

import meshmark
from meshlab_filters.cli import main
from meshlab_filters.io import load_mesh, save_mesh_like

from .conftest import MESHES, marked_copy, shared_mesh

SHARED = sorted(p.name for p in MESHES.glob("*") if p.suffix in {".obj", ".off", ".ply"})


def verify_json(capsys, original, suspect, key, *extra):
    capsys.readouterr()
    code = main(["verify", str(original), str(suspect), "--key", str(key), "--json", *extra])
    return code, json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("name", SHARED)
def test_embed_then_verify_recovers_every_bit_on_every_shared_mesh(name, tmp_path, capsys):
    src = shared_mesh(name)
    out, key = tmp_path / f"marked{src.suffix}", tmp_path / "key.json"
    assert main(["embed", str(src), str(out), "--key", str(key), "--seed", "7", "--quiet"]) == 0
    code, doc = verify_json(capsys, src, out, key)
    assert code == 0 and doc["present"] and doc["correlation"] == 1.0 and doc["bit_errors"] == 0
    code, doc = verify_json(capsys, src, src, key)
    assert code == 1 and not doc["present"]
    # a copy watermarked under another key reads absent
    original = load_mesh(src)
    V_other, _ = meshmark.embed(original.V, original.F, seed=8)
    other = tmp_path / f"other{src.suffix}"
    save_mesh_like(original, V_other, other)
    code, doc = verify_json(capsys, src, other, key)
    assert code == 1 and not doc["present"] and doc["correlation"] < 0.8


@pytest.fixture(scope="module")
def marked_cow(tmp_path_factory):
    return marked_copy(tmp_path_factory.mktemp("cli"), "cow.obj", "cow.obj", 3)


def run_error(capsys, argv):
    capsys.readouterr()
    code = main(argv)
    err = capsys.readouterr().err.strip()
    return code, err


def assert_one_clear_line(code, err, *words):
    assert code == 2
    assert err.startswith("meshmark: error:") and len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    for w in words:
        assert w.lower() in err.lower(), err


@pytest.mark.parametrize("content, words", [
    (None, ["does not exist"]),
    (b"", ["empty"]),
    (b"v 0 0 0\nv 1 0 0\nf 1 2 3\n", []),                     # face index out of range
    (b"\x00\x01garbage\xff" * 40, []),
    (b"v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n", ["nan"]),
])
def test_bad_input_mesh_is_one_clear_error_line_and_no_output(tmp_path, capsys, content, words):
    src = tmp_path / "bad.obj"
    if content is not None:
        src.write_bytes(content)
    out, key = tmp_path / "out.obj", tmp_path / "key.json"
    code, err = run_error(capsys, ["embed", str(src), str(out), "--key", str(key)])
    assert_one_clear_line(code, err, *words)
    assert not out.exists() and not key.exists()


def test_truncated_binary_ply_is_rejected(tmp_path, capsys):
    raw = shared_mesh("igea.ply").read_bytes()
    src = tmp_path / "cut.ply"
    src.write_bytes(raw[: len(raw) // 2])
    code, err = run_error(capsys, ["embed", str(src), str(tmp_path / "o.ply"), "--key",
                                   str(tmp_path / "k.json")])
    assert_one_clear_line(code, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.ply"]


def test_unknown_extension_is_rejected(tmp_path, capsys):
    src = tmp_path / "mesh.xyzzy"
    src.write_text("hello")
    code, err = run_error(capsys, ["embed", str(src), str(tmp_path / "o.obj"), "--key",
                                   str(tmp_path / "k.json")])
    assert_one_clear_line(code, err)


def test_mesh_too_small_for_the_payload(tmp_path, capsys):
    src = tmp_path / "tet.obj"
    src.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    code, err = run_error(capsys, ["embed", str(src), str(tmp_path / "o.obj"), "--key",
                                   str(tmp_path / "k.json")])
    assert_one_clear_line(code, err, "too small")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tet.obj"]


def test_key_from_another_mesh_is_rejected(marked_cow, capsys):
    code, err = run_error(capsys, ["verify", str(shared_mesh("elephant.obj")),
                                   str(marked_cow / "marked.obj"), "--key",
                                   str(marked_cow / "key.json")])
    assert_one_clear_line(code, err, "wrong original")


@pytest.mark.parametrize("edit", ["truncate", "hand-edit", "not-json"])
def test_corrupt_or_hand_edited_key_is_rejected(marked_cow, tmp_path, capsys, edit):
    text = (marked_cow / "key.json").read_text()
    bad = tmp_path / "key.json"
    if edit == "truncate":
        bad.write_text(text[: len(text) // 2])
    elif edit == "hand-edit":
        doc = json.loads(text)
        doc["watermark"] = "1" * doc["bits"]
        bad.write_text(json.dumps(doc))
    else:
        bad.write_text("this is not a key")
    code, err = run_error(capsys, ["verify", str(marked_cow / "cow.obj"),
                                   str(marked_cow / "marked.obj"), "--key", str(bad)])
    assert_one_clear_line(code, err, "key")


def test_output_in_a_missing_folder_is_rejected(marked_cow, tmp_path, capsys):
    code, err = run_error(capsys, ["embed", str(marked_cow / "cow.obj"),
                                   str(tmp_path / "nowhere" / "o.obj"), "--key",
                                   str(tmp_path / "k.json")])
    assert_one_clear_line(code, err, "does not exist")
    assert not (tmp_path / "k.json").exists()


def test_inputs_are_never_overwritten_without_force(marked_cow, capsys):
    src = marked_cow / "cow.obj"
    before = src.read_bytes()
    code, err = run_error(capsys, ["embed", str(src), str(src), "--key",
                                   str(marked_cow / "k2.json")])
    assert_one_clear_line(code, err, "input")
    assert src.read_bytes() == before and not (marked_cow / "k2.json").exists()
    code, err = run_error(capsys, ["embed", str(src), str(marked_cow / "marked.obj"), "--key",
                                   str(marked_cow / "k3.json")])
    assert_one_clear_line(code, err, "exists", "--force")


def test_force_overwrites_output_atomically(marked_cow, capsys):
    out = marked_cow / "marked2.obj"
    out.write_text("old")
    assert main(["embed", str(marked_cow / "cow.obj"), str(out), "--key",
                 str(marked_cow / "k4.json"), "--seed", "3", "--force", "--quiet"]) == 0
    V = load_mesh(out).V
    assert len(V) == 2903
    assert not [p for p in marked_cow.iterdir() if p.name.startswith(".")]


def test_verify_exit_codes_and_json_fields(marked_cow, capsys):
    code, doc = verify_json(capsys, marked_cow / "cow.obj", marked_cow / "marked.obj",
                            marked_cow / "key.json")
    assert code == 0
    for field in ("present", "correlation", "threshold", "bits", "bit_errors",
                  "false_positive_probability", "message"):
        assert field in doc
    # the unmarked original reads absent; the threshold given is reported back (a
    # threshold outside (0, 1] is refused: tests/test_hostile.py)
    code, doc = verify_json(capsys, marked_cow / "cow.obj", marked_cow / "cow.obj",
                            marked_cow / "key.json", "--threshold", "0.9")
    assert code == 1 and doc["threshold"] == 0.9


def test_message_payload_is_decoded_by_verify(tmp_path, capsys):
    src = shared_mesh("elephant.obj")
    out, key = tmp_path / "m.obj", tmp_path / "k.json"
    assert main(["embed", str(src), str(out), "--key", str(key), "--message", "ACME 2026",
                 "--quiet"]) == 0
    code, doc = verify_json(capsys, src, out, key)
    assert code == 0 and doc["message"] == "ACME 2026"


def test_max_mrms_budget_is_met(tmp_path, capsys):
    from meshlab_filters.distance import mrms

    src = shared_mesh("cow.obj")
    out, key = tmp_path / "m.obj", tmp_path / "k.json"
    capsys.readouterr()
    assert main(["embed", str(src), str(out), "--key", str(key), "--max-mrms", "0.01",
                 "--json"]) == 0
    reported = json.loads(capsys.readouterr().out)["mrms"]
    a, b = load_mesh(src), load_mesh(out)
    measured = mrms(a.V, a.F, b.V, b.F)
    assert measured <= 0.01 + 1e-9 and measured > 0.009
    assert reported == pytest.approx(measured, rel=1e-3)
    assert meshmark.verify(a.V, a.F, b.V, b.F, meshmark.Key.load(key)).correlation == 1.0


def test_embed_tangent_option_sets_the_keys_tangential_gain(tmp_path, capsys):
    src = shared_mesh("cow.obj")
    gains = {}
    for value in ("0", "1.5"):
        out, key = tmp_path / f"m{value}.obj", tmp_path / f"k{value}.json"
        assert main(["embed", str(src), str(out), "--key", str(key), "--seed", "3",
                     "--tangent", value, "--quiet"]) == 0
        gains[value] = meshmark.Key.load(key).tangent
        code, doc = verify_json(capsys, src, out, key)
        assert code == 0 and doc["correlation"] == 1.0
    assert gains["0"] == 0.0 and gains["1.5"] > 0.0
    capsys.readouterr()
    # argparse's own usage error: main returns 2 (one line) instead of raising SystemExit
    code = main(["embed", str(src), str(tmp_path / "x.obj"), "--key", str(tmp_path / "x.json"),
                 "--tangent", "-1"])
    err = capsys.readouterr().err
    assert code == 2 and "--tangent" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.obj").exists()


def test_embed_prints_its_distortion_and_writes_the_preview(tmp_path, capsys):
    src = shared_mesh("cow.obj")
    out, key, png = tmp_path / "m.obj", tmp_path / "k.json", tmp_path / "p.png"
    capsys.readouterr()
    assert main(["embed", str(src), str(out), "--key", str(key), "--seed", "3",
                 "--preview", str(png), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)["distortion"]
    assert 0 < d["mrms_percent"] < 0.05 and 0 < d["msdm2"] < 1 and d["msdm2_skipped"] is None
    assert png.read_bytes()[:4] == b"\x89PNG"
    # the preview is one of the embed's outputs: an existing one stops it before any work
    code, err = run_error(capsys, ["embed", str(src), str(tmp_path / "n.obj"), "--key",
                                   str(tmp_path / "n.json"), "--preview", str(png)])
    assert_one_clear_line(code, err, "exists")
    assert not (tmp_path / "n.obj").exists() and not (tmp_path / "n.json").exists()


def test_verify_report_keeps_the_verdict_as_exit_code(marked_cow, tmp_path, capsys):
    report = tmp_path / "r.html"
    code, doc = verify_json(capsys, marked_cow / "cow.obj", marked_cow / "cow.obj",
                            marked_cow / "key.json", "--report", str(report))
    assert code == 1 and not doc["present"] and doc["report"] == str(report)
    html = report.read_text(encoding="utf-8")
    assert "was NOT found" in html and "cow.obj" in html
    code, err = run_error(capsys, ["verify", str(marked_cow / "cow.obj"),
                                   str(marked_cow / "marked.obj"), "--key",
                                   str(marked_cow / "key.json"), "--report", str(report)])
    assert_one_clear_line(code, err, "exists")
