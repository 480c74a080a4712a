"""A key verifies in another process whose eigen-solver returns flipped eigenvectors."""

import subprocess
import sys
import textwrap

import numpy as np
import pytest

import meshmark

SCRIPT = textwrap.dedent("""
    import sys, numpy as np
    import meshmark, meshmark.spectral as spectral
    real_solve = spectral.lowest_eigenpairs
    rng = np.random.default_rng(int(sys.argv[3]))
    flips = [0]

    def flipped_solve(L, count, solver=None):                 # every solver path
        lam, B = real_solve(L, count, solver)
        signs = rng.choice([-1.0, 1.0], B.shape[1])
        flips[0] += int((signs < 0).sum())
        return lam, B * signs                                  # sign flipped on purpose

    spectral.lowest_eigenpairs = flipped_solve
    spectral.SOLVER = sys.argv[5]
    if sys.argv[4] == "no-canonical":                         # prove the test can fail
        spectral.canonical_signs = lambda B, V: B
    data = np.load(sys.argv[1])
    key = meshmark.Key.load(sys.argv[2])
    try:
        r = meshmark.verify(data["V"], data["F"], data["Vw"], data["F"], key)
        print(r.correlation, flips[0])
    except meshmark.KeyMismatchError as exc:
        print("mismatch", exc)
""")


@pytest.fixture(scope="module")
def saved(tmp_path_factory, cow):
    V, F = cow
    V_w, key = meshmark.embed(V, F, seed=21)
    folder = tmp_path_factory.mktemp("canon")
    np.savez(folder / "mesh.npz", V=V, F=F, Vw=V_w)
    key.save(folder / "key.json")
    return folder


def run(folder, seed, mode, solver="auto"):
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(folder / "mesh.npz"),
                          str(folder / "key.json"), str(seed), mode, solver],
                         capture_output=True, text=True, timeout=300, check=True)
    return out.stdout.strip()


@pytest.mark.parametrize(("seed", "solver"), [(1, "auto"), (2, "partial"), (3, "full")])
def test_key_verifies_in_a_second_process_with_flipped_eigenvectors(saved, seed, solver):
    correlation, flips = run(saved, seed, "canonical", solver).split()
    assert float(correlation) == 1.0
    assert int(flips) > 100  # the patched solver really was the one verify used


def test_without_canonical_signs_the_flip_is_caught_by_the_band_checksum(saved):
    out = run(saved, 1, "no-canonical")
    assert out.startswith("mismatch") and "spectral basis" in out
