"""The owner registry against hostile or damaged input (issue 12): one regression test
per reproduction of the registry part."""

from __future__ import annotations

import json
import os
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from meshmark.registry import Registry, RegistryError
from meshmark.registry.descriptors import DESCRIPTOR_LENGTH, DESCRIPTOR_VERSION, N_ROWS

from .conftest import grid_mesh, shared_mesh

KEY = json.dumps({"scheme": "meshmark", "seed": 1})


def write_obj(path: Path, V: np.ndarray, F: np.ndarray) -> Path:
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in V]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F]
    path.write_text("\n".join(lines) + "\n")
    return path


def run(argv: list[str], capsys) -> tuple[int, str, list[str]]:
    """Run the command line: (exit code, stdout, stderr lines)."""
    from meshlab_filters.cli import main

    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err.strip().splitlines()


def one_error_line(err: list[str], *needles: str) -> None:
    assert len(err) == 1 and err[0].startswith("meshmark: error:"), err
    for needle in needles:
        assert needle in err[0], err


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (recursive) and its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def small_registry(root: Path, n: int = 3) -> list[int]:
    """A registry with ``n`` grid-mesh entries (random descriptors of the real size);
    returns their ids."""
    ids = []
    rng = np.random.default_rng(0)
    with Registry(root) as reg:
        for i in range(n):
            src = write_obj(root.parent / f"g{i}.obj", *grid_mesh(8, seed=i))
            desc = rng.random(N_ROWS * DESCRIPTOR_LENGTH).astype(np.float32)
            ids.append(reg.add(src, json.dumps({"i": i}), desc,
                               descriptor_version=DESCRIPTOR_VERSION, n_vertices=64,
                               n_faces=98).id)
    return ids


# -- ids, rows ------------------------------------------------------------------------------
def test_removing_an_id_beyond_sqlite_integers_is_one_line_exit_2(tmp_path, capsys):
    small_registry(tmp_path / "reg", 1)
    code, _, err = run(["remove", "1000000000000000000000000000000", "--registry",
                        str(tmp_path / "reg")], capsys)
    assert code == 2
    one_error_line(err, "no registry entry with id 1000000000000000000000000000000")


def test_a_damaged_row_is_named_by_list_and_verify_and_remove_deletes_it(tmp_path, capsys):
    root = tmp_path / "reg"
    ids = small_registry(root, 2)
    con = sqlite3.connect(root / "registry.sqlite3")
    con.execute("UPDATE entries SET n_vertices = 'abc' WHERE id = ?", (ids[0],))
    con.commit()
    con.close()
    for argv in (["list"], ["list", "--json"],
                 ["verify", str(shared_mesh("cow.obj")), "--registry"]):
        if argv[-1] != "--registry":
            argv = argv + ["--registry"]
        code, out, err = run(argv + [str(root)], capsys)
        assert code == 2 and out == ""
        one_error_line(err, f"registry entry {ids[0]} is damaged", "n_vertices = 'abc'")
    code, out, _ = run(["remove", str(ids[0]), "--registry", str(root)], capsys)
    assert code == 0 and "damaged" in out
    with Registry(root, mode="read") as reg:
        assert [e.id for e in reg.list()] == ids[1:]


def test_a_row_whose_address_leaves_objects_is_never_followed(tmp_path):
    root = tmp_path / "reg"
    ids = small_registry(root, 1)
    victim = tmp_path / "victim.obj"
    victim.write_text("precious")
    con = sqlite3.connect(root / "registry.sqlite3")
    con.execute("UPDATE entries SET sha256 = '../../victim'")
    con.commit()
    con.close()
    with Registry(root, mode="write") as reg:
        with pytest.raises(RegistryError, match="damaged"):
            reg.get(ids[0])
        assert reg.remove(ids[0]) is None
    assert victim.read_text() == "precious"


# -- read-only commands create and modify nothing ----------------------------------------------
@pytest.mark.parametrize("command", ["list", "identify", "verify", "remove"])
def test_commands_on_a_missing_registry_create_nothing(tmp_path, capsys, command):
    missing = tmp_path / "nowhere" / "reg"
    argv = {"list": ["list"], "identify": ["identify", str(shared_mesh("cow.obj"))],
            "verify": ["verify", str(shared_mesh("cow.obj"))], "remove": ["remove", "1"]}
    code, out, err = run(argv[command] + ["--registry", str(missing)], capsys)
    assert code == 2 and out == ""
    one_error_line(err, f"no registry at {missing}")
    assert not (tmp_path / "nowhere").exists()


def test_read_only_commands_leave_an_existing_registry_byte_identical(tmp_path, capsys):
    root = tmp_path / "reg"
    small_registry(root, 2)
    before = snapshot(root)
    for argv in (["list"], ["list", "--json"]):
        assert run(argv + ["--registry", str(root)], capsys)[0] == 0
    with Registry(root, mode="read") as reg:
        assert len(reg.list()) == 2
        with pytest.raises(RegistryError, match="read-only"):
            reg.remove(1)
    assert snapshot(root) == before


# -- foreign and damaged databases ----------------------------------------------------------
def _foreign(root: Path, *, wal: bool = False, app_id: int = 0) -> bytes:
    root.mkdir(parents=True)
    con = sqlite3.connect(root / "registry.sqlite3")
    if wal:
        con.execute("PRAGMA journal_mode = WAL")
    if app_id:
        con.execute(f"PRAGMA application_id = {app_id}")
    con.execute("CREATE TABLE photos (id INTEGER, name TEXT)")
    con.execute("INSERT INTO photos VALUES (1, 'x')")
    con.commit()
    con.close()
    return (root / "registry.sqlite3").read_bytes()


@pytest.mark.parametrize("wal, app_id", [(False, 0), (True, 0), (False, 1234)])
def test_another_programs_database_is_refused_before_any_write(tmp_path, capsys, wal, app_id):
    root = tmp_path / "reg"
    original = _foreign(root, wal=wal, app_id=app_id)
    for mode in ("create", "write", "read"):
        with pytest.raises(RegistryError, match="not a meshmark registry"):
            Registry(root, mode=mode)
    code, _, err = run(["list", "--registry", str(root)], capsys)
    assert code == 2
    one_error_line(err, "not a meshmark registry")
    # not switched to WAL, not given our application id, no side files
    assert (root / "registry.sqlite3").read_bytes() == original
    assert sorted(p.name for p in root.iterdir()) == ["registry.sqlite3"]


def test_garbage_in_the_index_pages_is_reported_as_damage(tmp_path, capsys):
    root = tmp_path / "reg"
    small_registry(root, 3)
    db = root / "registry.sqlite3"
    con = sqlite3.connect(db)
    pages = [r[0] for r in con.execute("SELECT rootpage FROM sqlite_master WHERE type = "
                                       "'index'")]
    size = con.execute("PRAGMA page_size").fetchone()[0]
    con.close()
    with open(db, "r+b") as f:  # 8 KiB: both index root pages
        for page in pages[:2]:
            f.seek((page - 1) * size)
            f.write(np.random.default_rng(0).bytes(size))
    with sqlite3.connect(db) as con:  # every query of ours would still run
        assert len(con.execute("SELECT id, name, n_vertices FROM entries").fetchall()) == 3
    damaged = db.read_bytes()
    for argv in (["list"], ["identify", str(shared_mesh("cow.obj"))]):
        code, out, err = run(argv + ["--registry", str(root)], capsys)
        assert code == 2 and out == ""
        one_error_line(err, "registry is damaged:")
    with pytest.raises(RegistryError, match="registry is damaged"):
        Registry(root)  # nor is anything written into it
    assert db.read_bytes() == damaged


# -- register: the key's fingerprint, duplicates --------------------------------------------
@pytest.fixture(scope="module")
def cow_keys(tmp_path_factory):
    """The cow original, 6 keys of it (seeds 1–6, 16 bits, 100-vertex patches), the
    copy marked with key 6, and the cow's registry descriptor (computed once: ~10 s)."""
    import meshmark
    from meshlab_filters.io import load_mesh
    from meshmark.registry.descriptors import augmented_descriptors

    folder = tmp_path_factory.mktemp("cow")
    original = folder / "cow.obj"
    original.write_bytes(shared_mesh("cow.obj").read_bytes())
    mesh = load_mesh(original)
    keys = []
    for seed in range(1, 7):
        V_w, key = meshmark.embed(mesh.V, mesh.F, seed=seed, bits=16, patch_size=100)
        keys.append(key.save(folder / f"key{seed}.json"))
    marked = write_obj(folder / "marked6.obj", V_w, mesh.F)
    return {"original": original, "keys": keys, "marked": marked, "folder": folder,
            "descriptor": augmented_descriptors(mesh.V, mesh.F)}


def _register_all(root: Path, cow_keys: dict) -> list[int]:
    """Register the cow with each of its 6 keys (the descriptor computed once)."""
    import meshmark

    ids = []
    with Registry(root) as reg:
        for path in cow_keys["keys"]:
            done = reg.register(cow_keys["original"], meshmark.Key.load(path).to_json(),
                                cow_keys["descriptor"], descriptor_version=DESCRIPTOR_VERSION,
                                n_vertices=2903, n_faces=5804)
            ids.append(done.entry.id)
    return ids


def test_register_refuses_a_key_whose_fingerprint_is_not_the_originals(tmp_path, capsys,
                                                                       cow_keys):
    from meshlab_filters.io import load_mesh

    mesh = load_mesh(cow_keys["original"])
    moved = write_obj(tmp_path / "moved.obj", mesh.V + [0.01, 0.0, 0.0], mesh.F)
    root = tmp_path / "reg"
    code, out, err = run(["register", str(moved), "--key", str(cow_keys["keys"][0]),
                          "--registry", str(root)], capsys)
    assert code == 2 and out == ""
    one_error_line(err, "fingerprint")
    assert not root.exists()  # nothing half-done either


def test_duplicates_are_detected_and_other_keys_of_one_original_reported(tmp_path, capsys):
    root = tmp_path / "reg"
    src = write_obj(tmp_path / "g.obj", *grid_mesh(8))
    key_a = json.dumps({"digest": "a" * 64, "x": 1})
    with Registry(root) as reg:
        first = reg.register(src, key_a, np.ones(12), descriptor_version=1, n_vertices=64,
                             n_faces=98)
        assert not first.existing and first.same_original == ()
        # the same key document, formatted differently: the same digest
        again = reg.register(src, json.dumps(json.loads(key_a), indent=2), np.ones(12),
                             descriptor_version=1, n_vertices=64, n_faces=98)
        assert again.existing and again.entry == first.entry and len(reg) == 1
        other = reg.register(src, json.dumps({"digest": "b" * 64}), np.ones(12),
                             descriptor_version=1, n_vertices=64, n_faces=98)
        assert not other.existing and other.same_original == (first.entry.id,)
        assert len(reg) == 2
    assert not list((root / "objects").glob(".tmp-*"))


def test_register_through_the_command_line_says_already_registered(tmp_path, capsys,
                                                                   cow_keys, monkeypatch):
    import meshlab_filters.cli.registry as cli_registry

    # the descriptor is the slow part and is not what this test is about
    monkeypatch.setattr(cli_registry, "augmented_descriptors",
                        lambda V, F: cow_keys["descriptor"])
    root = str(tmp_path / "reg")
    argv = ["register", str(cow_keys["original"]), "--registry", root, "--key"]
    code, out, _ = run(argv + [str(cow_keys["keys"][0])], capsys)
    assert code == 0 and "registered" in out
    code, out, _ = run(argv + [str(cow_keys["keys"][0]), "--json"], capsys)
    doc = json.loads(out)
    assert code == 0 and doc["existing"] is True and doc["id"] == 1
    code, out, _ = run(argv + [str(cow_keys["keys"][1])], capsys)
    assert code == 0 and "also registered with other keys as id 1" in out
    with Registry(root, mode="read") as reg:
        assert len(reg) == 2


# -- verify --registry: every close candidate, a clear "no match" -----------------------------
def test_the_sixth_per_customer_copy_reads_present(tmp_path, capsys, cow_keys):
    root = tmp_path / "reg"
    ids = _register_all(root, cow_keys)
    code, out, _ = run(["verify", str(cow_keys["marked"]), "--registry", str(root),
                        "--json"], capsys)
    doc = json.loads(out)
    assert code == 0 and doc["present"] is True and doc["matched"] is True
    assert doc["original"]["id"] == ids[5] and doc["reason"] is None
    assert [t["id"] for t in doc["tried"]] == ids and doc["untried"] == 0
    assert doc["candidates"] == 6
    code, out, _ = run(["verify", str(cow_keys["marked"]), "--registry", str(root)], capsys)
    assert code == 0 and f"original: id {ids[5]} (cow.obj)" in out and "{" not in out

    # a limit below the candidates is never silent
    code, out, _ = run(["verify", str(cow_keys["marked"]), "--registry", str(root),
                        "--max-candidates", "3", "--json"], capsys)
    doc = json.loads(out)
    assert code == 1 and doc["matched"] is False and doc["untried"] == 3
    assert len(doc["tried"]) == 3 and "3 candidate(s) left untried" in doc["reason"]
    code, out, _ = run(["verify", str(cow_keys["marked"]), "--registry", str(root),
                        "--max-candidates", "3"], capsys)
    assert code == 1 and "3 more candidate(s) not tried" in out


def test_no_registered_original_matches_is_its_own_result(tmp_path, capsys, cow_keys):
    root = tmp_path / "reg"
    ids = _register_all(root, cow_keys)
    with Registry(root, mode="write") as reg:
        for i in ids[1:]:
            reg.remove(i)
    unmarked = str(cow_keys["original"])
    code, out, _ = run(["verify", unmarked, "--registry", str(root), "--json"], capsys)
    doc = json.loads(out)
    assert code == 1 and doc["present"] is False and doc["matched"] is False
    assert "absent with every candidate tried" in doc["reason"]
    assert doc["correlation"] is None and doc["bits"] is None and doc["original"] is None
    assert [t["id"] for t in doc["tried"]] == ids[:1] and doc["tried"][0]["present"] is False
    code, out, _ = run(["verify", unmarked, "--registry", str(root)], capsys)
    assert code == 1 and out.startswith("no registered original matches")
    assert "0/0 bit errors" not in out and f"tried id {ids[0]} (cow.obj)" in out


def test_an_empty_registry_matches_nothing(tmp_path, capsys):
    root = tmp_path / "reg"
    Registry(root).close()
    code, out, _ = run(["verify", str(shared_mesh("cow.obj")), "--registry", str(root),
                        "--json"], capsys)
    doc = json.loads(out)
    assert code == 1 and doc["matched"] is False and doc["reason"] == "the registry has no entries"


def test_candidates_that_cannot_be_verified_are_an_error_not_absent(tmp_path, capsys,
                                                                    cow_keys):
    root = tmp_path / "reg"
    ids = _register_all(root, cow_keys)
    with Registry(root, mode="read") as reg:
        os.remove(reg.get(ids[0]).object_path)
    code, out, err = run(["verify", str(cow_keys["marked"]), "--registry", str(root)],
                         capsys)
    assert code == 2 and out == ""
    one_error_line(err, "could be verified", "stored original is missing")


def test_rerank_registers_each_distinct_original_once(tmp_path):
    from meshmark.registry import Match
    from meshmark.registry.identify import rerank

    from .test_registry import _load

    loads: list[Path] = []

    def load(path):
        loads.append(path)
        return _load(path)

    desc = np.ones(12, np.float32)
    with Registry(tmp_path / "reg") as reg:
        spot = reg.add(shared_mesh("spot.obj"), KEY, desc, descriptor_version=1,
                       n_vertices=1, n_faces=1)
        cows = [reg.add(shared_mesh("cow.obj"), json.dumps({"customer": i}), desc,
                        descriptor_version=1, n_vertices=1, n_faces=1) for i in range(3)]
        V, F = _load(shared_mesh("cow.obj"))
        matches = [Match(spot, 0.010)] + [Match(c, 0.011) for c in cows]
        ranked = rerank(V * 2.0, F, matches, load=load)
    assert len(loads) == 2  # spot once, the three cow copies once
    assert [m.entry.id for m in ranked] == [c.id for c in cows] + [spot.id]
