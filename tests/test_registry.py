"""Owner registry (meshmark.registry) and its command line (meshlab_filters.cli.registry)."""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import sqlite3
import time
from pathlib import Path

import numpy as np
import pytest

from meshmark.errors import MeshmarkError
from meshmark.registry import Registry, RegistryError, default_registry_dir
from meshmark.registry.descriptors import DESCRIPTOR_VERSION

from .conftest import grid_mesh, shared_mesh

KEY = json.dumps({"scheme": "meshmark", "seed": 1})


def write_obj(path: Path, V: np.ndarray, F: np.ndarray) -> Path:
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in V]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F]
    path.write_text("\n".join(lines) + "\n")
    return path


def fake_descriptor(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).random(12).astype(np.float32)


def l1(q, db):
    return np.abs(db - q[None]).sum(axis=1)


def test_register_list_get_remove_round_trip(tmp_path):
    src = write_obj(tmp_path / "grid.obj", *grid_mesh(10))
    with Registry(tmp_path / "reg") as reg:
        entry = reg.add(src, KEY, fake_descriptor(1), descriptor_version=DESCRIPTOR_VERSION,
                        n_vertices=100, n_faces=162)
        assert entry.object_path == tmp_path / "reg" / "objects" / (
            hashlib.sha256(src.read_bytes()).hexdigest() + ".obj")
        assert entry.object_path.read_bytes() == src.read_bytes()
        assert [e.id for e in reg.list()] == [entry.id]
        assert reg.key_json(entry.id) == KEY
        np.testing.assert_array_equal(reg.descriptor(entry.id), fake_descriptor(1))
    with Registry(tmp_path / "reg") as reg:  # persisted
        assert reg.get(entry.id) == entry
        removed = reg.remove(entry.id)
        assert removed == entry
        assert reg.list() == []
        assert not entry.object_path.exists()
        with pytest.raises(RegistryError, match="no registry entry"):
            reg.get(entry.id)


def test_registering_the_same_file_and_key_twice_returns_the_same_entry(tmp_path):
    src = write_obj(tmp_path / "grid.obj", *grid_mesh(10))
    with Registry(tmp_path / "reg") as reg:
        a = reg.add(src, KEY, fake_descriptor(1), descriptor_version=1, n_vertices=1, n_faces=1)
        b = reg.add(src, KEY, fake_descriptor(1), descriptor_version=1, n_vertices=1, n_faces=1)
        assert a == b and len(reg) == 1
        assert not list((tmp_path / "reg" / "objects").glob(".tmp-*"))


def test_shared_object_file_survives_removal_of_one_of_its_entries(tmp_path):
    src = write_obj(tmp_path / "grid.obj", *grid_mesh(10))
    with Registry(tmp_path / "reg") as reg:
        a = reg.add(src, KEY, fake_descriptor(1), descriptor_version=1, n_vertices=1, n_faces=1)
        b = reg.add(src, "{}", fake_descriptor(2), descriptor_version=1, n_vertices=1, n_faces=1)
        reg.remove(a.id)
        assert b.object_path.exists()
        reg.remove(b.id)
        assert not b.object_path.exists()


def test_key_that_is_not_a_json_object_is_rejected(tmp_path):
    src = write_obj(tmp_path / "grid.obj", *grid_mesh(10))
    with Registry(tmp_path / "reg") as reg, pytest.raises(RegistryError, match="JSON"):
        reg.add(src, "not json", fake_descriptor(1), descriptor_version=1, n_vertices=1,
                n_faces=1)


def _register_many(root: str, folder: str, worker: int, count: int) -> None:
    with Registry(root) as reg:
        for i in range(count):
            V, F = grid_mesh(8, seed=100 * worker + i)
            src = write_obj(Path(folder) / f"w{worker}-{i}.obj", V, F)
            reg.add(src, json.dumps({"worker": worker, "i": i}), fake_descriptor(i),
                    descriptor_version=1, n_vertices=len(V), n_faces=len(F))


def test_two_processes_registering_at_once_keep_every_entry_and_a_sound_database(tmp_path):
    root = tmp_path / "reg"
    Registry(root).close()
    ctx = multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=_register_many, args=(str(root), str(tmp_path), w, 15))
             for w in (1, 2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    with Registry(root) as reg:
        entries = reg.list()
        assert len(entries) == 30
        keys = {json.loads(reg.key_json(e.id))["worker"] for e in entries}
        assert keys == {1, 2}
        assert all(e.object_path.is_file() for e in entries)
        assert reg.integrity_check() == "ok"
    assert not list((root / "objects").glob(".tmp-*"))


def test_corrupt_database_file_is_a_clear_registry_error(tmp_path):
    root = tmp_path / "reg"
    root.mkdir()
    (root / "registry.sqlite3").write_bytes(b"this is not a database" * 100)
    with pytest.raises(RegistryError, match="corrupt or not a meshmark registry"):
        Registry(root)
    assert issubclass(RegistryError, MeshmarkError)


def test_database_of_another_program_is_refused(tmp_path):
    root = tmp_path / "reg"
    root.mkdir()
    con = sqlite3.connect(root / "registry.sqlite3")
    con.execute("CREATE TABLE photos (id INTEGER)")
    con.commit()
    con.close()
    with pytest.raises(RegistryError, match="without meshmark tables"):
        Registry(root)


def test_corrupt_database_through_the_command_line_is_one_line_exit_2(tmp_path, capsys):
    from meshlab_filters.cli import main

    root = tmp_path / "reg"
    root.mkdir()
    (root / "registry.sqlite3").write_bytes(b"\x00garbage" * 512)
    assert main(["list", "--registry", str(root)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("meshmark: error:") and "corrupt" in err[0]


def test_default_location_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("MESHMARK_REGISTRY", str(tmp_path / "elsewhere"))
    assert default_registry_dir() == tmp_path / "elsewhere"
    monkeypatch.delenv("MESHMARK_REGISTRY")
    assert default_registry_dir().parts[-2:] == ("meshmark", "registry")


def test_entries_of_another_descriptor_version_are_ignored_by_identify(tmp_path):
    with Registry(tmp_path / "reg") as reg:
        old = reg.add_descriptors([("old", np.zeros(7, np.float32))],
                                  descriptor_version=DESCRIPTOR_VERSION - 1)
        new = reg.add_descriptors([("new", fake_descriptor(1))],
                                  descriptor_version=DESCRIPTOR_VERSION)
        best = reg.identify(fake_descriptor(1), descriptor_version=DESCRIPTOR_VERSION,
                            distance=l1, top=5)
    assert [m.entry.id for m in best] == new and old[0] not in [m.entry.id for m in best]


def _load(path):
    from meshlab_filters.cli.registry import _load as load

    return load(path)


def _two_real_entries(reg: Registry):
    """cow and spot registered with their real files (descriptors are not used here)."""
    entries = {}
    for name in ("cow.obj", "spot.obj"):
        entries[name] = reg.add(shared_mesh(name), KEY, fake_descriptor(1),
                                descriptor_version=DESCRIPTOR_VERSION, n_vertices=1, n_faces=1)
    return entries, _load(shared_mesh("cow.obj"))


def test_rerank_puts_the_original_that_fits_the_suspect_first(tmp_path):
    from meshmark.registry import Match
    from meshmark.registry.identify import rerank

    with Registry(tmp_path / "reg") as reg:
        entries, (V, F) = _two_real_entries(reg)
        suspect = V * 3.0 + [1.0, 2.0, 3.0]  # the descriptor ranked spot first, barely
        matches = [Match(entries["spot.obj"], 0.010), Match(entries["cow.obj"], 0.012)]
        ranked = rerank(suspect, F, matches, load=_load)
    assert [m.entry.name for m in ranked] == ["cow.obj", "spot.obj"]
    assert ranked[0].residual < 1e-6 and ranked[1].residual > 0.1
    assert ranked[0].distance == 0.012  # the descriptor distance is kept


def test_rerank_leaves_a_clear_descriptor_winner_alone(tmp_path):
    from meshmark.registry import Match
    from meshmark.registry.identify import RERANK_RATIO, rerank

    with Registry(tmp_path / "reg") as reg:
        entries, (V, F) = _two_real_entries(reg)
        matches = [Match(entries["spot.obj"], 0.01),
                   Match(entries["cow.obj"], 0.01 * RERANK_RATIO * 1.01)]
        ranked = rerank(V, F, matches, load=_load)
    assert ranked == matches and all(m.residual is None for m in ranked)


def test_rerank_keeps_the_descriptor_order_when_originals_are_missing(tmp_path):
    from meshmark.registry import Match
    from meshmark.registry.identify import rerank

    V, F = grid_mesh(10)
    with Registry(tmp_path / "reg") as reg:
        ids = reg.add_descriptors([("a", fake_descriptor(1)), ("b", fake_descriptor(2))],
                                  descriptor_version=DESCRIPTOR_VERSION)
        matches = [Match(reg.get(ids[0]), 0.010), Match(reg.get(ids[1]), 0.011)]
        ranked = rerank(V, F, matches, load=_load)
    assert [m.entry.id for m in ranked] == ids
    assert all(m.residual == float("inf") for m in ranked)


def test_identify_among_a_thousand_entries_takes_under_a_second(tmp_path):
    from meshmark.registry.descriptors import DESCRIPTOR_LENGTH, N_ROWS
    from meshmark.registry.identify import registry_distance

    rng = np.random.default_rng(0)
    rows = rng.random((1000, N_ROWS, DESCRIPTOR_LENGTH)).astype(np.float32)
    rows /= rows.reshape(1000, N_ROWS, 3, -1).sum(-1).repeat(DESCRIPTOR_LENGTH // 3, -1)
    with Registry(tmp_path / "reg") as reg:
        ids = reg.add_descriptors([(f"s{i}", r) for i, r in enumerate(rows)],
                                  descriptor_version=DESCRIPTOR_VERSION)
        query = rows[637, 0]
        t = time.perf_counter()
        best = reg.identify(query, descriptor_version=DESCRIPTOR_VERSION,
                            distance=registry_distance, top=3)
        assert time.perf_counter() - t < 1.0
    assert best[0].entry.id == ids[637] and best[0].distance == 0.0


# -- command line, end to end (needs the core's embed/verify and the main CLI) -----------
def test_identify_and_verify_end_to_end_through_the_command_line(tmp_path, capsys):
    cli = pytest.importorskip("meshlab_filters.cli")
    pytest.importorskip("meshlab_filters.io")
    pytest.importorskip("meshlab_filters.attacks")
    main = cli.main
    reg = str(tmp_path / "reg")
    cow, spot = shared_mesh("cow.obj"), shared_mesh("spot.obj")
    for name, src in (("cow", cow), ("spot", spot)):
        assert main(["embed", str(src), str(tmp_path / f"{name}-marked.obj"), "--key",
                     str(tmp_path / f"{name}.json"), "--seed", "7", "--quiet"]) == 0
        assert main(["register", str(src), "--key", str(tmp_path / f"{name}.json"),
                     "--registry", reg]) == 0
    capsys.readouterr()
    assert main(["list", "--registry", reg, "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert [e["name"] for e in listed] == ["cow.obj", "spot.obj"]

    suspect = tmp_path / "suspect.obj"
    assert main(["attack", "noise", str(tmp_path / "cow-marked.obj"), str(suspect),
                 "--level", "0.1", "--seed", "3"]) == 0
    capsys.readouterr()
    assert main(["identify", str(suspect), "--registry", reg, "--json"]) == 0
    ranked = json.loads(capsys.readouterr().out)
    assert ranked[0]["name"] == "cow.obj" and ranked[0]["rank"] == 1

    assert main(["verify", str(suspect), "--registry", reg, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["present"] is True and doc["original"]["name"] == "cow.obj"

    # an unmarked mesh is found as its own original, but carries no watermark
    assert main(["verify", str(shared_mesh("block.off")), "--registry", reg, "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["present"] is False

    assert main(["remove", str(listed[0]["id"]), "--registry", reg]) == 0
    capsys.readouterr()
    assert main(["list", "--registry", reg, "--json"]) == 0
    assert [e["name"] for e in json.loads(capsys.readouterr().out)] == ["spot.obj"]
