"""meshmark.welding: seam-split meshes are marked without cracks, verified like welded ones."""

from __future__ import annotations

import numpy as np
import pytest

import meshmark
from meshmark.errors import KeyMismatchError, MeshError
from meshmark.mesh import unique_edges
from meshmark.welding import embed_welded, scatter, verify_welded, weld

from .conftest import grid_mesh


def split_along(V: np.ndarray, F: np.ndarray, side: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cut (V, F) open the way an exporter does at a UV seam.

    side: (t,) bool; vertices used by faces of both sides are duplicated (appended at the
    end, bit-identical positions) and the ``side`` faces use the copies.
    """
    a = np.zeros(len(V), bool)
    b = np.zeros(len(V), bool)
    a[F[~side].ravel()] = True
    b[F[side].ravel()] = True
    seam = np.flatnonzero(a & b)
    copy = np.arange(len(V))
    copy[seam] = len(V) + np.arange(len(seam))
    F2 = F.copy()
    F2[side] = copy[F[side]]
    return np.vstack([V, V[seam]]), F2


def split_cow(cow):
    V, F = cow
    c = (V[F].mean(axis=1))
    return split_along(V, F, c[:, 0] > np.median(V[:, 0]))


def test_weld_undoes_a_seam_split():
    V, F = grid_mesh(20)
    Vs, Fs = split_along(V, F, V[F].mean(axis=1)[:, 0] > 0.5)
    assert len(Vs) > len(V)
    Vw, Fw, rep = weld(Vs, Fs)
    assert len(Vw) == len(V)
    assert np.array_equal(Vw[rep], Vs)
    # the same graph as the unsplit grid (welded numbering = first-copy order = V's)
    assert np.array_equal(Vw, V)
    assert np.array_equal(unique_edges(Fw), unique_edges(F))


def test_exact_weld_treats_signed_zeros_as_equal_and_tolerance_is_relative():
    V, F = grid_mesh(6)
    V[0] = [0.0, 0.0, 0.0]
    Vs = np.vstack([V, [[-0.0, 0.0, -0.0]], V[5] + [1e-12, 0, 0]])
    Fs = np.vstack([F, [[len(V), 1, 6], [len(V) + 1, 4, 10]]])
    _, _, rep = weld(Vs, Fs)
    assert rep[len(V)] == rep[0]
    assert rep[len(V) + 1] != rep[5]              # 1e-12 apart: distinct when exact
    _, _, rep_tol = weld(Vs, Fs, tol=1e-9)       # diagonal ≈ 1.4: 1e-12 < 1.4e-9
    assert rep_tol[len(V) + 1] == rep_tol[5]
    with pytest.raises(MeshError):
        weld(Vs, Fs, tol=-1.0)


def test_weld_drops_degenerate_and_duplicated_faces():
    V, F = grid_mesh(5)
    # a double-sided copy of every face, on duplicated vertices
    Vs = np.vstack([V, V])
    Fs = np.vstack([F, F[:, ::-1] + len(V)])
    Vw, Fw, _ = weld(Vs, Fs)
    assert len(Vw) == len(V) and len(Fw) == len(F)


def test_scatter_gives_every_copy_the_same_position_or_displacement():
    V, F = grid_mesh(8)
    Vs, Fs = split_along(V, F, V[F].mean(axis=1)[:, 1] > 0.5)
    Vw, _, rep = weld(Vs, Fs)
    d = np.random.default_rng(1).standard_normal(Vw.shape)
    assert np.array_equal(scatter(Vw + d, rep), (Vw + d)[rep])
    out = scatter(Vw + d, rep, V=Vs, V_welded=Vw)
    assert np.allclose(out - Vs, d[rep], atol=1e-15)
    with pytest.raises(MeshError):
        scatter(Vw[:3], rep)


def test_embed_welded_opens_no_crack_and_verifies_like_the_welded_mesh(cow):
    Vs, Fs = split_cow(cow)
    Vw, Fw, rep = weld(Vs, Fs)
    n_copies = len(Vs) - len(Vw)
    assert n_copies > 20
    V_marked, key = embed_welded(Vs, Fs, seed=7)
    # every copy of a position still coincides exactly (bit for bit)
    groups = [np.flatnonzero(rep == r) for r in np.flatnonzero(np.bincount(rep) > 1)]
    assert all(np.array_equal(V_marked[g], np.repeat(V_marked[g[:1]], len(g), 0))
               for g in groups)
    assert key.extra["welded"]["welded_vertices"] == len(Vw)
    # without welding the same embed moves the copies apart: the crack this prevents
    V_naive, _ = meshmark.embed(Vs, Fs, seed=7)
    gap = max(float(np.abs(V_naive[g] - V_naive[g[0]]).max()) for g in groups)
    assert gap > 0
    res = verify_welded(Vs, Fs, V_marked, Fs, key)
    ref = meshmark.verify(Vw, Fw, V_marked[np.unique(rep, return_index=True)[1]], Fw, key)
    assert res.present and ref.present
    assert res.correlation == ref.correlation and res.bit_errors == ref.bit_errors
    # an attack that moves the copies apart (per-vertex noise) is averaged, still found
    rng = np.random.default_rng(3)
    noisy = V_marked + 2e-4 * np.ptp(Vs, axis=0).max() * rng.uniform(-1, 1, Vs.shape)
    assert verify_welded(Vs, Fs, noisy, Fs, key).present
    # a key made on the welded mesh is refused for another original
    V2, F2 = grid_mesh(30)
    with pytest.raises(KeyMismatchError):
        verify_welded(V2, F2, V2, F2, key)


def test_unreferenced_twins_are_not_welded_and_stay_put():
    V, F = grid_mesh(12)
    Vs = np.vstack([V, V[:5]])                   # 5 unreferenced copies of used vertices
    Vw, Fw, rep = weld(Vs, F)
    assert len(Vw) == len(Vs)
    V_marked, _ = embed_welded(Vs, F, seed=1, bits=8)
    assert np.array_equal(V_marked[len(V):], Vs[len(V):])
