"""The original's band bases cached for repeat verifies (meshmark.bases_cache, issue 13)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import meshmark
import meshmark.verification as verification
from meshmark.bases_cache import original_bases, read_bases, write_bases
from meshmark.spectral import BandBasis

from .conftest import grid_mesh, shared_mesh


@pytest.fixture(scope="module")
def marked():
    V, F = grid_mesh(40)
    V_w, key = meshmark.embed(V, F, seed=5, bits=16, band=0.1)
    return V, F, V_w, key


def _suspect(V_w: np.ndarray, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return V_w + rng.normal(0.0, 2e-4, V_w.shape)


def _no_solve(*args, **kwargs):
    raise AssertionError("verify solved the original's bases although a valid cache was given")


def test_cached_verify_is_bit_identical_and_solves_nothing(tmp_path, marked, monkeypatch):
    V, F, V_w, key = marked
    bases = original_bases(V, F, key)
    path = tmp_path / "b.npz"
    write_bases(path, bases, key_digest="k1")
    cached = read_bases(path, key_digest="k1")
    assert cached is not None and len(cached) == len(bases)
    for a, b in zip(bases, cached, strict=True):
        np.testing.assert_array_equal(a.B, b.B)
        np.testing.assert_array_equal(a.eigenvalues, b.eigenvalues)
        np.testing.assert_array_equal(a.positions, b.positions)
        assert a.B.flags.f_contiguous == b.B.flags.f_contiguous  # same BLAS rounding
    Vs = _suspect(V_w)
    fresh = meshmark.verify(V, F, Vs, F, key)
    monkeypatch.setattr(verification, "spectral_frame", _no_solve)
    again = meshmark.verify(V, F, Vs, F, key, bases=cached)
    assert again.to_dict() == fresh.to_dict()
    assert again.present


def test_a_stale_or_damaged_cache_is_solved_afresh_with_the_same_verdict(marked):
    V, F, V_w, key = marked
    bases = original_bases(V, F, key)
    Vs = _suspect(V_w, 2)
    fresh = meshmark.verify(V, F, Vs, F, key).to_dict()
    flipped = [BandBasis(-b.B if p == 0 else b.B, b.eigenvalues, b.positions)
               for p, b in enumerate(bases)]
    other = original_bases(V, F, meshmark.embed(V, F, seed=6, bits=16, band=0.05)[1])
    for stale in (flipped, bases[:-1], other, [BandBasis(b.B[:-1], b.eigenvalues,
                                                         b.positions) for b in bases]):
        assert meshmark.verify(V, F, Vs, F, key, bases=stale).to_dict() == fresh


def test_unreadable_cache_files_read_as_no_cache(tmp_path, marked):
    V, F, _, key = marked
    good = tmp_path / "good.npz"
    write_bases(good, original_bases(V, F, key), key_digest="k1")
    assert read_bases(tmp_path / "missing.npz", key_digest="k1") is None
    assert read_bases(good, key_digest="another key") is None
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[:2000])
    assert read_bases(cut, key_digest="k1") is None
    pickled = tmp_path / "pickled.npz"
    with open(pickled, "wb") as f:  # object arrays need pickles: never loaded
        np.savez(f, format=np.int64(1), key_digest=np.array("k1"),
                 rows=np.array([3], dtype=object), cols=np.array([1]),
                 fortran=np.array([False]), vectors=np.zeros(3), eigenvalues=np.zeros(1),
                 positions=np.zeros(1, dtype=np.int64))
    assert read_bases(pickled, key_digest="k1") is None
    (tmp_path / "text.npz").write_text("not a zip")
    assert read_bases(tmp_path / "text.npz", key_digest="k1") is None
    with np.load(good) as z:
        parts = {k: z[k] for k in z.files}
    for name, value in (("format", np.int64(99)), ("vectors", parts["vectors"][:-1]),
                        ("cols", parts["cols"] + 1000),
                        ("vectors", np.full_like(parts["vectors"], np.nan))):
        bad = tmp_path / f"bad-{name}.npz"
        with open(bad, "wb") as f:
            np.savez(f, **{**parts, name: value})
        assert read_bases(bad, key_digest="k1") is None, name


def test_register_stores_the_cache_and_verify_registry_uses_it(tmp_path, capsys,
                                                                monkeypatch):
    cli = pytest.importorskip("meshlab_filters.cli")
    main = cli.main
    reg_dir = tmp_path / "reg"
    cow = shared_mesh("cow.obj")
    marked_obj, key = tmp_path / "marked.obj", tmp_path / "key.json"
    assert main(["embed", str(cow), str(marked_obj), "--key", str(key), "--seed", "4",
                 "--quiet"]) == 0
    assert main(["register", str(cow), "--key", str(key), "--registry", str(reg_dir)]) == 0
    cached = list((reg_dir / "bases").glob("*.npz"))
    assert len(cached) == 1
    from meshmark.files import file_sha256

    assert cached[0].name.startswith(file_sha256(cow) + "-")
    capsys.readouterr()
    assert main(["verify", str(marked_obj), "--registry", str(reg_dir), "--json"]) == 0
    uncached = json.loads(capsys.readouterr().out)
    monkeypatch.setattr(verification, "spectral_frame", _no_solve)
    assert main(["verify", str(marked_obj), "--registry", str(reg_dir), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["present"] is True
    monkeypatch.undo()
    cached[0].write_bytes(b"damaged")  # a damaged cache costs time, not the verdict
    assert main(["verify", str(marked_obj), "--registry", str(reg_dir), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["statistic"] == uncached["statistic"] and doc["present"] is True
    entry_id = doc["original"]["id"]
    assert main(["remove", str(entry_id), "--registry", str(reg_dir)]) == 0
    assert not cached[0].exists()
    assert main(["register", str(cow), "--key", str(key), "--registry", str(reg_dir),
                 "--no-bases-cache"]) == 0
    assert list(Path(reg_dir / "bases").glob("*.npz")) == []
