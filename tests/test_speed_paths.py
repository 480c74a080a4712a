"""Issue 13 speed paths: threads, the partial eigen-solve, streamed embedding, BLAS limits.

Whatever ``jobs`` is and whichever solver runs, a key and a watermarked mesh must be the
same (bitwise for ``jobs``; to float noise, with the same band checksums and verdict,
for the two solvers), and the BLAS thread settings must be left as they were found.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from threadpoolctl import threadpool_info

import meshmark
import meshmark.spectral as spectral
import meshmark.watermark as watermark
from meshmark.parallel import ordered_map, resolve_jobs
from meshmark.partition import local_components, local_laplacian

from .conftest import grid_mesh


def symmetric_grid(n: int) -> tuple[np.ndarray, np.ndarray]:
    """An n×n grid, both diagonals of every square crossed by a centre vertex: the graph
    has the square's symmetry group, so its combinatorial Laplacian (connectivity only)
    has repeated eigenvalues from the lowest non-zero one on. The positions are jittered
    and bumpy: on an exactly flat symmetric grid some band vectors are orthogonal to the
    centred geometry, and their canonical sign is float noise (``canonical_signs``)."""
    x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    V = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1))
    a = (j * n + i).ravel()
    c = n * n + np.arange(len(a))  # centre vertex of each square
    centres = np.stack([x[:-1, :-1].ravel() + 0.5, y[:-1, :-1].ravel() + 0.5,
                        np.zeros(len(a))], axis=1)
    F = np.concatenate([np.stack([a, a + 1, c], 1), np.stack([a + 1, a + n + 1, c], 1),
                        np.stack([a + n + 1, a + n, c], 1), np.stack([a + n, a, c], 1)])
    V = np.vstack([V, centres])
    rng = np.random.default_rng(n)
    V += rng.uniform(-0.1, 0.1, V.shape) * [1, 1, 0]
    V[:, 2] = 0.3 * np.sin(0.7 * V[:, 0]) * np.cos(0.4 * V[:, 1]) + 0.05 * V[:, 0]
    return V, F.astype(np.int64)


def blas_state() -> list[tuple[str, str, int]]:
    return sorted((d["internal_api"], d["filepath"], d["num_threads"])
                  for d in threadpool_info())


@pytest.fixture(scope="module")
def bumpy() -> tuple[np.ndarray, np.ndarray]:
    return grid_mesh(40, seed=3)


@pytest.mark.parametrize("scheme", ["meshmark", "paper", "ohbuchi"])
def test_jobs_one_and_two_give_bitwise_the_same_key_and_mesh(bumpy, scheme):
    V, F = bumpy
    kw = dict(seed=5, scheme=scheme, patch_size=100)
    V1, key1 = meshmark.embed(V, F, jobs=1, **kw)
    V2, key2 = meshmark.embed(V, F, jobs=2, **kw)
    assert key1.n_patches >= 8
    assert np.array_equal(V1, V2)
    assert np.array_equal(key1.band_checksum, key2.band_checksum)
    assert np.array_equal(key1.labels, key2.labels)
    r1 = meshmark.verify(V, F, V1, F, key1, jobs=1)
    r2 = meshmark.verify(V, F, V2, F, key2, jobs=2)
    assert r1.present and r2.present
    assert r1.to_dict() == r2.to_dict()


def test_streamed_embed_equals_the_held_bases_path(bumpy, monkeypatch):
    V, F = bumpy
    # explicit bits and band: the capacity-aware defaults plan with the same size bounds
    # this test takes away from the second embed
    kw = dict(seed=2, patch_size=100, bits=32, band=0.1, jobs=2)
    V_s, key_s = meshmark.embed(V, F, **kw)
    # no size known before solving: embed holds every basis, as before issue 13
    monkeypatch.setattr(watermark, "band_size_bound", lambda n, start, count: None)
    V_h, key_h = meshmark.embed(V, F, **kw)
    assert np.array_equal(V_s, V_h)
    assert np.array_equal(key_s.band_checksum, key_h.band_checksum)


def test_a_band_shorter_than_planned_falls_back_to_held_bases(monkeypatch):
    # 60 separate triangles form one sub-mesh: eigenvalues 0 and 3 (twice) per triangle,
    # all repeated, so its band is empty although the plan expected 18 vectors
    rng = np.random.default_rng(0)
    tri_V = rng.standard_normal((180, 3))
    tri_F = np.arange(180, dtype=np.int64).reshape(60, 3)
    Vg, Fg = grid_mesh(20, seed=1)
    V = np.vstack([tri_V + [5.0, 0, 0], Vg])
    F = np.vstack([tri_F, Fg + len(tri_V)])
    held = []
    real = watermark.spectral_frame
    monkeypatch.setattr(watermark, "spectral_frame",
                        lambda *a, **k: held.append(1) or real(*a, **k))
    labels = np.where(np.arange(len(V)) < 180, 0, 1).astype(np.int32)
    monkeypatch.setattr(watermark, "partition_vertices", lambda *a, **k: labels)
    V_w, key = meshmark.embed(V, F, seed=1, bits=8, patch_size=290, jobs=2)
    assert held == [1]  # the streamed pass stopped at sub-mesh 0
    assert key.n_patches == 2
    assert np.array_equal(V_w[:180], V[:180])  # the empty band moved nothing
    r = meshmark.verify(V, F, V_w, F, key, jobs=1)
    assert r.present and r.bit_errors == 0


def test_partial_and_full_solvers_pick_the_same_band_on_a_symmetric_grid():
    V, F = symmetric_grid(12)
    verts = np.arange(len(V))
    edges = meshmark.mesh.unique_edges(F)
    L = local_laplacian(verts, edges)
    assert local_components(verts, edges) == spectral.null_space_size(L) == 1
    lam = np.linalg.eigvalsh(L)
    scale = 2.0 * L.diagonal().max()
    assert (np.diff(lam[:40]) < spectral.REPEATED_GAP * scale).sum() >= 5  # repeated ones
    count = 25
    full = spectral.band_basis(L, V, 0, count, solver="full")
    part = spectral.band_basis(L, V, 0, count, solver="partial")
    assert np.array_equal(full.positions, part.positions)
    assert len(full.positions) == count
    assert not np.array_equal(full.positions, np.arange(1, count + 1))  # gaps were skipped
    np.testing.assert_allclose(part.B, full.B, atol=1e-9)
    assert abs(spectral.band_checksum(part, V) - spectral.band_checksum(full, V)) < 1e-10


def test_ctypes_dsyevr_equals_scipy_eigh():
    L = local_laplacian(np.arange(len(grid_mesh(15)[0])),
                        meshmark.mesh.unique_edges(grid_mesh(15)[1]))
    w, z = spectral._partial_evr(L, 30)
    w_ref, z_ref = scipy.linalg.eigh(L, subset_by_index=[0, 29], driver="evr")
    np.testing.assert_allclose(w, w_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.abs(z), np.abs(z_ref), rtol=0, atol=1e-12)


@pytest.mark.parametrize("mesh", ["bumpy", "symmetric"])
def test_keys_agree_between_the_partial_and_the_full_solver(bumpy, mesh, monkeypatch):
    V, F = bumpy if mesh == "bumpy" else symmetric_grid(16)
    kw = dict(seed=9, patch_size=120)
    monkeypatch.setattr(spectral, "SOLVER", "partial")
    V_p, key_p = meshmark.embed(V, F, **kw)
    monkeypatch.setattr(spectral, "SOLVER", "full")
    V_f, key_f = meshmark.embed(V, F, **kw)
    assert np.abs(key_p.band_checksum - key_f.band_checksum).max() < 1e-9  # key tol: 1e-6
    assert np.abs(V_p - V_f).max() < 1e-9 * np.abs(V).max()
    # a key made with one solver verifies with the other, same verdict either way
    rng = np.random.default_rng(0)
    noisy = V_p + 1e-4 * rng.standard_normal(V.shape)
    verdicts = []
    for solver, key in (("full", key_p), ("partial", key_f), ("partial", key_p)):
        monkeypatch.setattr(spectral, "SOLVER", solver)
        r = meshmark.verify(V, F, noisy, F, key)
        verdicts.append((r.present, r.bit_errors))
    assert verdicts[0] == verdicts[1] == verdicts[2]
    assert verdicts[0][0]


def test_flipped_eigenvectors_from_either_solver_still_verify(cow, monkeypatch):
    V, F = cow
    V_w, key = meshmark.embed(V, F, seed=4)
    real = spectral.lowest_eigenpairs
    rng = np.random.default_rng(7)

    def flipped(L, count, solver=None):
        lam, B = real(L, count, solver)
        return lam, B * rng.choice([-1.0, 1.0], B.shape[1])

    monkeypatch.setattr(spectral, "lowest_eigenpairs", flipped)
    assert meshmark.verify(V, F, V_w, F, key, jobs=1).correlation == 1.0
    monkeypatch.setattr(spectral, "canonical_signs", lambda B, V_local: B)
    with pytest.raises(meshmark.KeyMismatchError, match="spectral basis"):
        meshmark.verify(V, F, V_w, F, key, jobs=1)


def test_blas_thread_limits_are_restored(bumpy):
    V, F = bumpy
    before = blas_state()
    V_w, key = meshmark.embed(V, F, seed=1, patch_size=100, jobs=2)
    assert blas_state() == before
    meshmark.verify(V, F, V_w, F, key, jobs=2)
    assert blas_state() == before
    with pytest.raises(meshmark.MeshmarkError):  # a failing call restores them too
        meshmark.embed(V, F, seed=1, bits=10**6, patch_size=100, jobs=2)
    assert blas_state() == before


def test_ordered_map_keeps_order_and_bounds_look_ahead():
    import time

    started: list[int] = []

    def work(i: int) -> int:
        started.append(i)
        time.sleep(0.001)
        return i * i

    got = []
    for value in ordered_map(work, 60, 3):
        got.append(value)
        time.sleep(0.002)  # a slow consumer: the pool must not run far ahead of it
        assert max(started) < len(got) + 2 * 3  # window = 2 × jobs
    assert got == [i * i for i in range(60)]
    it = ordered_map(work, 1000, 2)
    assert [next(it) for _ in range(5)] == [0, 1, 4, 9, 16]
    it.close()  # cancels the rest without running it
    assert len(started) < 100


def test_jobs_must_be_positive_whole_numbers(bumpy):
    assert resolve_jobs(None) >= 1 and resolve_jobs(3) == 3
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError):
            resolve_jobs(bad)


def test_partition_from_given_edges_is_the_same(cow):
    from meshmark.partition import metis_available, partition_vertices

    if not metis_available():
        pytest.skip("pymetis is not installed")
    V, F = cow
    a = partition_vertices(F, len(V), patch_size=300, seed=4)
    b = partition_vertices(F, len(V), patch_size=300, seed=4,
                           edges=meshmark.mesh.unique_edges(F))
    assert np.array_equal(a, b)
