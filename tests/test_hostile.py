"""Issue 12: hostile files, keys and options. One regression test per reproduction.

Each failure must be one line on stderr and exit 2 (never 0 or 1, the verdict codes),
no traceback, no output file; hangs and blow-ups must end quickly (``timeout=``).
Most cases run ``main`` in-process (fast); the ones about the process itself (a FIFO
that would block, a closed pipe, /dev/full, kill -9) run the real command.
"""

from __future__ import annotations

import base64
import json
import os
import signal
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

import meshmark
from meshlab_filters.cli import main
from meshmark.errors import KeyFormatError, MeshError, ParameterError
from meshmark.formats import load_mesh
from meshmark.key import _digest

from .conftest import grid_mesh, shared_mesh

ROOT = Path(__file__).resolve().parents[1]


def _meshmark() -> list[str]:
    exe = Path(sys.executable).with_name("meshmark")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "meshlab_filters.cli"]


def write_obj(path: Path, V: np.ndarray, F: np.ndarray) -> Path:
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in V.tolist()]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F.tolist()]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """A folder with grid.obj, its marked copy marked.obj and key.json (seed 1)."""
    folder = tmp_path_factory.mktemp("hostile")
    V, F = grid_mesh(20)
    write_obj(folder / "grid.obj", V, F)
    assert main(["embed", str(folder / "grid.obj"), str(folder / "marked.obj"), "--key",
                 str(folder / "key.json"), "--seed", "1", "--quiet"]) == 0
    return folder


def run(capsys, argv: list[str]) -> tuple[int, str]:
    capsys.readouterr()
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err.strip()


def assert_refused(code: int, err: str, *words: str) -> None:
    assert code == 2, (code, err)
    assert len(err.splitlines()) == 1 and "error" in err, err
    assert "Traceback" not in err
    for w in words:
        assert w.lower() in err.lower(), err


def redigest(doc: dict) -> str:
    body = {k: v for k, v in doc.items() if k != "digest"}
    doc["digest"] = _digest(body)
    return json.dumps(doc)


# -- crashes that exited 1: mesh files -----------------------------------------------------

PLY_HEAD = ("ply\nformat {fmt} 1.0\nelement vertex {nv}\nproperty float x\nproperty float y\n"
            "property float z\nelement face {nf}\nproperty list {ct} int vertex_indices\n"
            "end_header\n")
TRI = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype="<f4").tobytes()


@pytest.mark.parametrize("name, data, words", [
    ("neg.ply", PLY_HEAD.format(fmt="ascii", nv=-4, nf=1, ct="uchar").encode()
     + b"0 0 0\n", ["negative"]),
    ("floatcount.ply", PLY_HEAD.format(fmt="binary_little_endian", nv=3, nf=1,
                                       ct="float").encode()
     + TRI + np.array([np.inf], "<f4").tobytes() + np.arange(3, dtype="<i4").tobytes(),
     ["count type"]),
    ("bigcount.ply", PLY_HEAD.format(fmt="binary_little_endian", nv=3, nf=1,
                                     ct="uint").encode()
     + TRI + np.array([4_000_000_000], "<u4").tobytes() + np.arange(3, dtype="<i4").tobytes(),
     ["4000000000"]),
    ("huge.ply", PLY_HEAD.format(fmt="binary_little_endian", nv=10**12, nf=1,
                                 ct="uchar").encode() + TRI, ["records"]),
    ("hugeascii.ply", PLY_HEAD.format(fmt="ascii", nv=10**15, nf=1, ct="uchar").encode()
     + b"0 0 0\n", ["records"]),
])
def test_hostile_ply_headers_are_refused(tmp_path, capsys, name, data, words):
    src = tmp_path / name
    src.write_bytes(data)
    with pytest.raises(MeshError):
        load_mesh(src)
    code, err = run(capsys, ["embed", src, tmp_path / "o.ply", "--key", tmp_path / "k.json"])
    assert_refused(code, err, *words)
    assert not (tmp_path / "o.ply").exists() and not (tmp_path / "k.json").exists()


HEAD3 = (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
         b"property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
         b"end_header\n0 0 0\n1 0 0\n0 1 0\n")


@pytest.mark.parametrize("name, data", [
    ("count.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n99999999999999999999 0 1 2\n"),
    ("index.ply", HEAD3 + b"3 0 1 99999999999999999999\n"),
    ("index.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99999999999999999999\n"),
    ("counts.off", b"OFF\n99999999999999999999 99999999999999999999 0\n0 0 0\n"),
])
def test_integers_beyond_64_bits_are_a_mesh_error(tmp_path, name, data):
    src = tmp_path / name
    src.write_bytes(data)
    with pytest.raises(MeshError):
        load_mesh(src)


@pytest.mark.parametrize("scale", [1e200, 1e308])
def test_coordinates_beyond_float_range_are_refused(tmp_path, capsys, scale):
    V, F = grid_mesh(8)
    with np.errstate(over="ignore"):
        src = write_obj(tmp_path / "big.obj", V * scale + scale, F)
    code, err = run(capsys, ["embed", src, tmp_path / "o.obj", "--key", tmp_path / "k.json"])
    assert_refused(code, err)
    assert not (tmp_path / "o.obj").exists() and not (tmp_path / "k.json").exists()
    with pytest.raises(MeshError):
        meshmark.embed(V * 1e200, F, seed=1)


def test_a_mesh_file_larger_than_the_cap_is_refused_before_reading(tmp_path):
    src = tmp_path / "big.obj"
    src.write_bytes(b"v 0 0 0\n" * 1000)
    with pytest.raises(MeshError, match="larger than the limit"):
        load_mesh(src, max_bytes=100)


# -- crashes that exited 1: options --------------------------------------------------------

@pytest.mark.parametrize("option, words", [
    (["--strength", "1e308"], ["strength", "0.05"]),
    (["--strength", "10"], ["strength", "0.05"]),
    (["--strength", "1e-320"], ["strength", "1e-06"]),
    (["--tangent", "1e308"], ["tangent", "4"]),
    (["--bits", "1000000000000000000"], ["bits", "16384"]),
    (["--max-mrms", "1e-12"], ["mrms", "0.0001"]),
    (["--message", "own\udcffer"], ["utf-8"]),        # argv of $'own\xffer'
    (["--patch-size", "10000000"], ["patch size", "5000"]),
])
def test_options_out_of_range_are_refused_with_the_range(work, tmp_path, capsys, option, words):
    code, err = run(capsys, ["embed", work / "grid.obj", tmp_path / "o.obj", "--key",
                             tmp_path / "k.json", *option])
    assert_refused(code, err, *words)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("value", ["-1", "nan", "0", "1.5", "inf"])
def test_threshold_out_of_range_is_refused(work, capsys, value):
    code, err = run(capsys, ["verify", work / "grid.obj", work / "grid.obj", "--key",
                             work / "key.json", "--threshold", value, "--json"])
    assert_refused(code, err, "threshold")


def test_the_library_validates_the_same_ranges(work):
    V, F = grid_mesh(20)
    for kwargs in (dict(strength=10.0), dict(strength=1e-320), dict(tangent=1e308),
                   dict(bits=10**18), dict(message="own\udcffer"), dict(seed=-1)):
        with pytest.raises(ParameterError):
            meshmark.embed(V, F, **kwargs)
    key = meshmark.Key.load(work / "key.json")
    for t in (-1.0, float("nan")):
        with pytest.raises(ParameterError, match="threshold"):
            meshmark.verify(V, F, V, F, key, threshold=t)


def test_a_strength_lost_in_the_coordinates_rounding_is_refused():
    V, F = grid_mesh(20)
    with pytest.raises(ParameterError, match="too small"):
        meshmark.embed(V + 1e12, F, seed=1, strength=1e-6)


def test_attack_levels_are_bounded(work, tmp_path, capsys):
    t0 = time.monotonic()
    code, err = run(capsys, ["attack", "smoothing", work / "grid.obj", tmp_path / "a.obj",
                             "--level", "1e12"])
    assert_refused(code, err, "10000")
    code, err = run(capsys, ["attack", "retopology", work / "grid.obj", tmp_path / "a.obj",
                             "--level", "1e-9"])
    assert_refused(code, err, "0.25")
    assert time.monotonic() - t0 < 30 and list(tmp_path.iterdir()) == []


# -- crashes that exited 1: keys -----------------------------------------------------------

def _key_variants(doc: dict) -> dict[str, str]:
    text = json.dumps(doc)
    out = {
        "nan": text.replace('"strength": ', '"strength": NaN, "_x": ', 1),
        "infinity": text.replace('"alpha": ', '"alpha": Infinity, "_y": ', 1),
        "overflow": text.replace('"alpha": ', '"alpha": 1e999, "_y": ', 1),
        "nested": "[" * 200_000,
    }
    for name, field, value in (("extra_list", "extra", [1, 2]), ("extra_str", "extra", "abc"),
                               ("tangent", "tangent", 1e308), ("bits", "bits", 10**9)):
        d = json.loads(text)
        d[field] = value
        out[name] = redigest(d)
    d = json.loads(text)
    d["message"], d["ecc"] = "hi", {"code": "conv-k7-r1/2+crc16", "bytes": "x"}
    out["ecc_bytes"] = redigest(d)
    d = json.loads(text)
    d["fingerprint"]["summary"] = ["a", "b"]
    out["summary"] = redigest(d)
    d = json.loads(text)
    d["extra"] = {"a": json.loads("[" * 40 + "1" + "]" * 40)}
    out["deep"] = redigest(d)
    return out


@pytest.mark.parametrize("variant", ["nan", "infinity", "overflow", "nested", "extra_list",
                                     "extra_str", "tangent", "bits", "ecc_bytes", "summary",
                                     "deep"])
def test_hostile_keys_are_refused(work, tmp_path, capsys, variant):
    doc = json.loads((work / "key.json").read_text())
    bad = tmp_path / "bad.json"
    bad.write_text(_key_variants(doc)[variant])
    with pytest.raises(KeyFormatError):
        meshmark.Key.load(bad)
    code, err = run(capsys, ["verify", work / "grid.obj", work / "marked.obj", "--key", bad])
    assert_refused(code, err, "bad.json")


def test_a_zlib_bomb_in_the_labels_is_refused_without_inflating_it(work, tmp_path):
    import resource

    doc = json.loads((work / "key.json").read_text())
    doc["labels"]["data"] = base64.b64encode(zlib.compress(b"\0" * 2**30, 9)).decode()
    bad = tmp_path / "bomb.json"
    bad.write_text(redigest(doc))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(KeyFormatError, match="count"):
        meshmark.Key.load(bad)
    grown_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
    assert grown_kb < 200_000  # the bomb inflates to 1 GiB; the cap reads 4 × count bytes


@pytest.mark.parametrize("target", ["/dev/zero", "/dev/null"])
def test_a_key_that_is_a_device_or_a_symlink_to_one_is_refused(work, tmp_path, capsys, target):
    link = tmp_path / "zero.json"
    link.symlink_to(target)
    code, err = run(capsys, ["verify", work / "grid.obj", work / "marked.obj", "--key", link])
    assert_refused(code, err, "not a regular file")


# -- hangs: FIFOs are never opened ---------------------------------------------------------

@pytest.mark.parametrize("as_key", [True, False])
def test_a_fifo_is_refused_instead_of_blocking(work, tmp_path, as_key):
    fifo = tmp_path / ("k.json" if as_key else "fifo.obj")
    os.mkfifo(fifo)
    argv = (["verify", work / "grid.obj", work / "marked.obj", "--key", fifo] if as_key
            else ["verify", fifo, work / "marked.obj", "--key", work / "key.json"])
    proc = subprocess.run([*_meshmark(), *map(str, argv)], capture_output=True, text=True,
                          timeout=120)
    assert_refused(proc.returncode, proc.stderr.strip(), "not a regular file")


# -- output streams and output folders -----------------------------------------------------

def test_a_closed_pipe_exits_2_quietly(work):
    cmd = " ".join([*_meshmark(), "verify", str(work / "grid.obj"), str(work / "marked.obj"),
                    "--key", str(work / "key.json"), "--json"])
    # the reader closes the pipe at once; the writer must not print a traceback
    proc = subprocess.run(["bash", "-c", f"{cmd} | true; echo ${{PIPESTATUS[0]}} >&2"],
                          capture_output=True, text=True, timeout=180)
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1] in ("0", "2")  # 0 if it wrote before close


def test_a_closed_pipe_in_process_is_exit_2(work, monkeypatch):
    class Closed:
        def write(self, _text):
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self):
            raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(sys, "stdout", Closed())
    assert main(["attack", "list"]) == 2


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")
def test_a_full_device_on_stdout_is_one_line(tmp_path):
    with open("/dev/full", "w") as full:
        proc = subprocess.run([*_meshmark(), "attack", "list"], stdout=full, stderr=subprocess.PIPE,
                              text=True, timeout=120)
    assert_refused(proc.returncode, proc.stderr.strip(), "standard output")


@pytest.mark.parametrize("where", ["/proc/meshmark-test", "missing-folder/x"])
def test_an_unwritable_output_or_key_is_one_line(work, tmp_path, capsys, where):
    target = where if where.startswith("/") else str(tmp_path / where)
    out = tmp_path / "o.obj"
    code, err = run(capsys, ["embed", work / "grid.obj", out, "--key", f"{target}.json"])
    assert_refused(code, err)
    code, err = run(capsys, ["embed", work / "grid.obj", f"{target}.obj", "--key",
                             tmp_path / "k.json"])
    assert_refused(code, err)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_folder_is_one_line(work, tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        code, err = run(capsys, ["embed", work / "grid.obj", ro / "o.obj", "--key",
                                 ro / "k.json"])
        assert_refused(code, err, "not writable")
    finally:
        ro.chmod(0o755)


# -- all or nothing ------------------------------------------------------------------------

def test_a_failing_register_step_leaves_no_output(work, tmp_path, capsys):
    (tmp_path / "notadir").write_text("x")
    out, key = tmp_path / "o.obj", tmp_path / "k.json"
    code, err = run(capsys, ["embed", work / "grid.obj", out, "--key", key, "--seed", "2",
                             "--register", "--registry", tmp_path / "notadir"])
    assert_refused(code, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notadir"]


def test_the_use_case_rolls_back_when_the_after_step_fails(tmp_path):
    from meshmark.formats import mesh_writer
    from meshmark.usecases import Output, embed_and_save

    V, F = grid_mesh(20)
    out, key = tmp_path / "o.obj", tmp_path / "k.json"

    def boom(_outcome):
        assert out.exists() and key.exists()  # the files exist when the step runs
        raise ParameterError("the last step failed")

    with pytest.raises(ParameterError):
        embed_and_save(V, F, key_path=key, seed=1,
                       outputs=[Output(out, lambda V_w: mesh_writer(V_w, F, out))], after=boom)
    assert list(tmp_path.iterdir()) == []


KILL_SCRIPT = r"""
import os, sys
import meshmark.files as files
real, calls = files._commit, []
def commit_then_die(tmp, path, force):
    real(tmp, path, force)
    calls.append(path)
    if len(calls) == int(sys.argv[1]):
        os.kill(os.getpid(), 9)        # SIGKILL: no cleanup at all
files._commit = commit_then_die
from meshlab_filters.cli import main
main(sys.argv[2:])
"""


@pytest.mark.parametrize("renames_before_kill", [1, 2])
def test_kill_9_between_the_renames_then_the_rerun_succeeds(work, tmp_path, renames_before_kill):
    from meshmark import files

    out, key = tmp_path / "o.obj", tmp_path / "k.json"
    argv = ["embed", str(work / "grid.obj"), str(out), "--key", str(key), "--seed", "3",
            "--quiet"]
    proc = subprocess.run([sys.executable, "-c", KILL_SCRIPT, str(renames_before_kill), *argv],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == -signal.SIGKILL
    # killed after the mesh's rename (1), or after both but before the command ended (2)
    assert out.exists() and key.exists() == (renames_before_kill == 2)
    time.sleep(files.STALE_AFTER + 0.5)
    # the rerun removes that half-done group (its inodes are in the commit journal)
    assert main(argv) == 0
    assert out.exists() and key.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    meshmark.Key.load(key)


def test_stale_temporary_files_of_a_killed_run_are_removed(work, tmp_path):
    from meshmark import files

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    stale = tmp_path / f".o.{dead}.abc123.tmp.obj"
    stale.write_text("half a mesh")
    old = time.time() - 60
    os.utime(stale, (old, old))
    live = tmp_path / f".o.{os.getpid()}.def456.tmp.obj"  # this process: never removed
    live.write_text("in progress")
    files.check_target(tmp_path / "o.obj")
    assert not stale.exists() and live.exists()


def test_read_only_commands_create_nothing(work, capsys):
    before = sorted(p.name for p in work.iterdir())
    code, _ = run(capsys, ["verify", work / "grid.obj", work / "marked.obj", "--key",
                           work / "key.json"])
    assert code == 0
    code, _ = run(capsys, ["attack", "list"])
    assert code == 0
    assert sorted(p.name for p in work.iterdir()) == before


# -- a secret seed by default --------------------------------------------------------------

def test_default_embeddings_draw_a_fresh_secret_seed():
    V, F = grid_mesh(20)
    V1, k1 = meshmark.embed(V, F)
    V2, k2 = meshmark.embed(V, F)
    assert k1.seed != k2.seed and not np.array_equal(V1, V2)
    assert 0 <= k1.seed < 2**63
    _, k3 = meshmark.embed(V, F, seed=5)  # reproducible on request
    _, k4 = meshmark.embed(V, F, seed=5)
    assert k3.seed == k4.seed == 5 and np.array_equal(k3.watermark, k4.watermark)


def test_the_filters_default_to_a_secret_seed(tmp_path):
    pymeshlab = pytest.importorskip("pymeshlab")
    from meshlab_filters.filters import embed_watermark

    seeds = []
    for i in range(2):
        ms = pymeshlab.MeshSet()
        ms.load_new_mesh(str(shared_mesh("cow.obj")))
        seeds.append(embed_watermark(ms, key_path=tmp_path / f"k{i}.json")["seed"])
    assert seeds[0] != seeds[1]


# -- the lead's before-stop checks ---------------------------------------------------------

def test_the_three_hook_commands_exit_2_without_traceback(tmp_path):
    V, F = grid_mesh(10)
    off = tmp_path / "s.off"
    off.write_text(f"OFF\n{len(V)} {len(F)} 0\n"
                   + "".join(f"{x} {y} {z}\n" for x, y, z in V)
                   + "".join(f"3 {a} {b} {c}\n" for a, b, c in F))
    (tmp_path / "g.ply").write_bytes(np.random.default_rng(0).bytes(2000))
    for argv in (["verify", "s.off", "g.ply", "--key", "none.json"],
                 ["embed", "g.ply", "o.ply", "--key", "k.json"],
                 ["verify", "s.off", "s.off", "--key", "s.off", "--threshold", "nan"]):
        proc = subprocess.run([*_meshmark(), *argv], cwd=tmp_path, capture_output=True,
                              text=True, timeout=180)
        assert_refused(proc.returncode, proc.stderr.strip())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.ply", "s.off"]
