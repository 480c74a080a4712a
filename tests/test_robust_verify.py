"""Each attack family round-trips through ``meshmark attack`` and ``meshmark verify``."""

from __future__ import annotations

import json

import pytest

from meshlab_filters.cli import main

from .conftest import marked_copy

# One level of each family of SPEC §4 (plus the paper's own and re-topology).
FAMILIES = [
    ("noise", "0.3"), ("smoothing", "30"), ("umbrella_smoothing", "10"),
    ("quantization", "8"), ("simplification", "70"), ("subdivision", "loop"),
    ("similarity", None), ("cropping", "30"), ("reordering", None), ("anisotropic", None),
    ("spectral_compression", "1000"), ("retopology", "1.0"), ("noise_then_simplify", None),
]


@pytest.fixture(scope="module")
def marked(tmp_path_factory):
    return marked_copy(tmp_path_factory.mktemp("robust"), "decimated-max.obj", "max.obj", 17)


def attack_then_verify(folder, capsys, source, name, level, seed):
    """``meshmark attack`` then ``meshmark verify --json``: (exit code, JSON document)."""
    attacked = folder / f"{source}-{name}.obj"
    argv = ["attack", name, str(folder / f"{source}.obj"), str(attacked), "--seed", str(seed)]
    if level is not None:
        argv += ["--level", level]
    assert main(argv) == 0
    capsys.readouterr()
    code = main(["verify", str(folder / "max.obj"), str(attacked), "--key",
                 str(folder / "key.json"), "--json"])
    return code, json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("name, level", FAMILIES, ids=[f[0] for f in FAMILIES])
def test_attacked_copy_verifies_present_through_the_command_line(marked, capsys, name, level):
    code, doc = attack_then_verify(marked, capsys, "marked", name, level, seed=5)
    assert code == 0 and doc["present"], doc
    assert doc["correlation"] >= 0.8


@pytest.mark.parametrize("name, level", [("smoothing", "30"), ("simplification", "70"),
                                         ("cropping", "30"), ("similarity", None)])
def test_unmarked_copy_stays_absent_after_the_attack(marked, capsys, name, level):
    code, doc = attack_then_verify(marked, capsys, "max", name, level, seed=6)
    assert code == 1 and not doc["present"] and doc["correlation"] < 0.8
