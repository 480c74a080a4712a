"""Property-based fuzzing (Hypothesis) of what meshmark reads from other people.

* mesh readers: random bytes and mutated valid OBJ/OFF/PLY files through
  ``meshmark.formats.load_mesh`` give a LoadedMesh or a MeshError, nothing else;
* key parser: mutated key JSON through ``Key.from_json`` gives a Key or a KeyFormatError;
* command line: random argv through ``main`` exits 0, 1 or 2, never a traceback.

Example counts are kept modest so the file runs in well under a minute on a loaded
machine (CI budget); ``deadline=None`` because the machine's load varies.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import meshmark
from meshlab_filters.cli import main
from meshmark.errors import KeyFormatError, MeshError
from meshmark.formats import LoadedMesh, load_mesh

from .conftest import grid_mesh

FUZZ = settings(max_examples=40, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])


def _valid_files() -> dict[str, bytes]:
    V, F = grid_mesh(4)
    obj = ("".join(f"v {x} {y} {z}\n" for x, y, z in V)
           + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F)).encode()
    off = (f"OFF\n{len(V)} {len(F)} 0\n" + "".join(f"{x} {y} {z}\n" for x, y, z in V)
           + "".join(f"3 {a} {b} {c}\n" for a, b, c in F)).encode()
    head = (f"ply\nformat {{}} 1.0\nelement vertex {len(V)}\nproperty float x\n"
            "property float y\nproperty float z\n"
            f"element face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n")
    ply_ascii = (head.format("ascii") + "".join(f"{x} {y} {z}\n" for x, y, z in V)
                 + "".join(f"3 {a} {b} {c}\n" for a, b, c in F)).encode()
    body = V.astype("<f4").tobytes() + b"".join(
        struct.pack("<B3i", 3, *map(int, t)) for t in F)
    ply_bin = head.format("binary_little_endian").encode() + body
    return {"obj": obj, "off": off, "ply": ply_ascii, "bin.ply": ply_bin}


VALID = _valid_files()


@st.composite
def mutated(draw, data: bytes) -> bytes:
    """``data`` with a few byte flips, insertions of tokens, deletions or a cut."""
    buf = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["flip", "insert", "delete", "cut", "token"]))
        i = draw(st.integers(0, max(len(buf) - 1, 0)))
        if op == "flip" and buf:
            buf[i] = draw(st.integers(0, 255))
        elif op == "insert":
            buf[i:i] = draw(st.binary(min_size=1, max_size=8))
        elif op == "delete" and buf:
            del buf[i:i + draw(st.integers(1, 16))]
        elif op == "cut":
            del buf[i:]
        else:
            buf[i:i] = draw(st.sampled_from(
                [b" -4", b" 4000000000", b" nan", b" inf", b" 1e308", b" float", b" -1",
                 b"\n", b" 99999999999999999999", b"\x00", b" uint", b" list"]))
    return bytes(buf)


def _load(tmp_path: Path, ext: str, data: bytes) -> None:
    path = tmp_path / f"m.{ext.split('.')[-1]}"
    path.write_bytes(data)
    try:
        mesh = load_mesh(path)
    except MeshError as exc:
        assert "\n" not in str(exc)
    else:
        assert isinstance(mesh, LoadedMesh)
        assert mesh.V.ndim == 2 and mesh.V.shape[1] == 3 and np.isfinite(mesh.V).all()
        assert mesh.F.ndim == 2 and mesh.F.shape[1] == 3
        assert mesh.F.min() >= 0 and mesh.F.max() < len(mesh.V)


@FUZZ
@given(ext=st.sampled_from(["obj", "off", "ply"]), data=st.binary(max_size=2000))
def test_random_bytes_load_or_raise_mesh_error(tmp_path, ext, data):
    _load(tmp_path, ext, data)


@FUZZ
@given(st.data())
def test_mutated_mesh_files_load_or_raise_mesh_error(tmp_path, data):
    ext = data.draw(st.sampled_from(sorted(VALID)))
    _load(tmp_path, ext, data.draw(mutated(VALID[ext])))


@pytest.fixture(scope="module")
def key_text() -> str:
    V, F = grid_mesh(12)
    return meshmark.embed(V, F, seed=3, bits=8)[1].to_json()


def _json_values():
    return st.recursive(
        st.none() | st.booleans() | st.integers(-2**70, 2**70)
        | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=8),
        lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c, max_size=4),
        max_leaves=12)


def _parse(text: str | bytes) -> None:
    try:
        key = meshmark.Key.from_json(text)
    except KeyFormatError as exc:
        assert "\n" not in str(exc)
    else:
        assert isinstance(key, meshmark.Key)
        key.to_json()  # a key that parses also serialises


@FUZZ
@given(st.data())
def test_mutated_key_fields_parse_or_raise_key_format_error(key_text, data):
    doc = json.loads(key_text)
    for _ in range(data.draw(st.integers(1, 3))):
        target = doc
        if data.draw(st.booleans()) and isinstance(doc.get("fingerprint"), dict):
            target = doc["fingerprint"] if data.draw(st.booleans()) else doc["labels"]
        name = data.draw(st.sampled_from(sorted(target)))
        target[name] = data.draw(_json_values())
    if data.draw(st.booleans()):  # re-sign it, as a forger would: the checks must hold
        from meshmark.key import _digest

        body = {k: v for k, v in doc.items() if k != "digest"}
        try:
            doc["digest"] = _digest(body)
        except ValueError:
            pass
    _parse(json.dumps(doc))


@FUZZ
@given(st.data())
def test_mutated_key_text_parses_or_raises_key_format_error(key_text, data):
    _parse(data.draw(mutated(key_text.encode())).decode("utf-8", "replace"))


@FUZZ
@given(st.binary(max_size=500))
def test_random_key_bytes_raise_key_format_error(data):
    _parse(data)


ARGS = st.sampled_from([
    "embed", "verify", "attack", "list", "--key", "--seed", "--bits", "--message",
    "--strength", "--max-mrms", "--tangent", "--threshold", "--level", "--json", "--force",
    "--patch-size", "--band", "--scheme", "smoothing", "noise", "-1", "0", "nan", "inf",
    "1e308", "1e-320", "4000000000", "own\udcffer", "", "missing.obj", "m.obj", "k.json",
    "--help", "--version", "-x", "--registry",
])


@settings(max_examples=30, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(argv=st.lists(ARGS, max_size=8))
def test_random_argv_exits_0_1_or_2_and_never_a_traceback(tmp_path, capsys, monkeypatch, argv):
    monkeypatch.chdir(tmp_path)
    before = set(tmp_path.iterdir())
    capsys.readouterr()
    code = main(argv)
    err = capsys.readouterr().err
    assert code in (0, 1, 2), (argv, code, err)
    assert "Traceback" not in err
    if code == 2:
        assert len(err.strip().splitlines()) <= 1, err
        assert set(tmp_path.iterdir()) == before  # a failure writes nothing
