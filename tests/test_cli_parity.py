"""Issue 15 part 3 and leftovers: the command line says what it does, lists one set of
attack names, reports one error in one line, and starts without pymeshlab."""

from __future__ import annotations

import re
import subprocess
import sys
from types import SimpleNamespace

import numpy as np

from meshlab_filters.cli import main
from meshmark.formats import load_mesh

from .conftest import grid_mesh


def test_embed_help_says_the_output_format_follows_the_outputs_extension(capsys):
    assert main(["embed", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for words in ("format follows OUTPUT's extension", "binary little-endian PLY",
                  "OFF in, OUTPUT.ply out gives a binary PLY", "only the vertex positions",
                  "USD is never written"):
        assert words in text, words


def test_off_in_ply_out_is_the_binary_float64_ply_the_help_promises(tmp_path, capsys):
    V, F = grid_mesh(20)
    src = tmp_path / "grid.off"
    src.write_text(f"OFF\n{len(V)} {len(F)} 0\n"
                   + "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in V.tolist())
                   + "".join(f"3 {a} {b} {c}\n" for a, b, c in F.tolist()))
    out = tmp_path / "marked.ply"
    assert main(["embed", str(src), str(out), "--key", str(tmp_path / "k.json"), "--seed", "1",
                 "--quiet"]) == 0
    head = out.read_bytes()[:200]
    assert head.startswith(b"ply\nformat binary_little_endian 1.0\n")
    assert b"property double x" in head
    got = load_mesh(out)
    assert got.F.tolist() == F.tolist() and got.coord_dtype == np.float64


def _listed_names(capsys) -> list[str]:
    capsys.readouterr()
    assert main(["attack", "list"]) == 0
    return [line.split()[0] for line in capsys.readouterr().out.splitlines() if line.strip()]


def test_attack_list_and_the_unknown_name_error_name_the_same_attacks(tmp_path, capsys):
    from meshlab_filters.attacks import ALL_ATTACKS, attack_names

    listed = _listed_names(capsys)
    assert main(["attack", "sharpen", str(tmp_path / "a.obj"), str(tmp_path / "b.obj")]) == 2
    err = capsys.readouterr().err.strip()
    named = re.search(r"valid attacks: (.*)$", err).group(1).split(", ")
    # one source: the names run_attack accepts, all of them, in the listing's order
    assert listed == named == attack_names() == list(ALL_ATTACKS)
    assert "sqrt3_subdivision" in listed and "subdivision" in listed


def test_a_bad_registry_id_is_one_line_and_exit_2(capsys, tmp_path):
    for argv in (["remove", "abc"], ["remove", "1.5", "--registry", str(tmp_path)],
                 ["registry", "remove", "abc"]):
        capsys.readouterr()
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "error" in err and "Traceback" not in err, err
    assert not any(tmp_path.iterdir())  # nothing created


def test_version_and_help_do_not_import_pymeshlab():
    code = ("import sys\nfrom meshlab_filters.cli import main\n"
            "for argv in (['--version'], ['--help'], ['attack', '--help'], "
            "['embed', '--help']):\n"
            "    assert main(argv) == 0, argv\n"
            "assert 'pymeshlab' not in sys.modules, 'pymeshlab imported'\n"
            "assert 'pxr' not in sys.modules, 'pxr imported'\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-500:]
    assert "meshmark 0." in proc.stdout


def test_the_demo_explains_a_verdict_that_is_not_the_expected_one():
    from meshlab_filters.demo import why_unexpected

    r = SimpleNamespace(statistic=2.1, max_false_positive=1e-6, false_alarm_probability=0.1,
                        log10_false_alarm=-1.0)
    missed = why_unexpected(r, True, 2904)
    assert "destroyed too much of the mark" in missed and "2,904-vertex" in missed
    assert "1e-06" in missed and "2.10" in missed
    assert "please report it" in why_unexpected(r, False, 2904)
