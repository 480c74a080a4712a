"""meshmark.alignment.registration: recovering similarity, anisotropic, cropped and
simplified suspects."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from meshmark.alignment.registration import register_to
from meshmark.errors import MeshError

pymeshlab = pytest.importorskip("pymeshlab")

MESHES = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"


def _load(name: str) -> tuple[np.ndarray, np.ndarray]:
    path = MESHES / name
    if not path.exists():
        pytest.skip(f"shared mesh {path} is not available")
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(path))
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)


def _simplify(V: np.ndarray, F: np.ndarray, removed: float) -> tuple[np.ndarray, np.ndarray]:
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F))
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=int(len(F) * (1 - removed)))
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)


def plane_crop(V: np.ndarray, F: np.ndarray, fraction: float, axis) -> tuple[np.ndarray,
                                                                          np.ndarray,
                                                                          np.ndarray]:
    """Remove the `fraction` of vertices farthest along `axis`; returns (V', F', kept ids)."""
    axis = np.asarray(axis, dtype=np.float64)
    d = V @ (axis / np.linalg.norm(axis))
    keep_v = d <= np.quantile(d, 1 - fraction)
    F2 = F[keep_v[F].all(1)]
    used = np.unique(F2)
    remap = np.full(len(V), -1)
    remap[used] = np.arange(len(used))
    return V[used], remap[F2], used


def _diag(V: np.ndarray) -> float:
    return float(np.linalg.norm(np.ptp(V, axis=0)))


@pytest.fixture(scope="module")
def cow():
    return _load("cow.obj")


@pytest.fixture(scope="module")
def maxplanck():
    return _load("decimated-max.obj")


def _similarity(seed: int, scale: float, diag: float):
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    t = rng.uniform(-5, 5, 3) * diag
    forward = lambda X: scale * X @ R.T + t  # noqa: E731
    inverse = lambda X: (X - t) @ R / scale  # noqa: E731
    return forward, inverse


@pytest.mark.parametrize("scale", [0.1, 10.0, 1.7])
def test_similarity_recovered_without_correspondence(cow, scale):
    V, F = cow
    diag = _diag(V)
    fwd, inv = _similarity(int(scale * 10), scale, diag)
    Vs = fwd(V)
    Fs = F[np.random.default_rng(1).permutation(len(F))]  # forces the ICP path
    reg = register_to(V, F, V_suspect=Vs, F_suspect=Fs)
    assert reg.affine is None
    assert abs(reg.scale * scale - 1) < 1e-10
    assert np.abs(reg.transform(Vs) - inv(Vs)).max() < 1e-9 * diag
    assert np.abs(reg.V - V).max() < 1e-9 * diag
    assert reg.rms < 1e-9 * diag and reg.inlier_fraction == 1.0


def test_same_connectivity_uses_correspondence(cow):
    V, F = cow
    diag = _diag(V)
    fwd, _ = _similarity(3, 0.25, diag)
    reg = register_to(V, F, V_suspect=fwd(V), F_suspect=F)
    assert np.abs(reg.V - V).max() < 1e-10 * diag
    assert reg.affine is None


def test_anisotropic_attack_recovered(maxplanck):
    # The paper's attack (§4.2): scale ×2 in Z, then rotate 20° about Y.
    V, F = maxplanck
    diag = _diag(V)
    A = Rotation.from_euler("y", 20, degrees=True).as_matrix() @ np.diag([1.0, 1.0, 2.0])
    Vs = V @ A.T
    reg = register_to(V, F, V_suspect=Vs, F_suspect=F[::-1].copy())
    assert reg.affine is not None
    assert np.abs(reg.affine - np.linalg.inv(A)).max() < 1e-8
    assert np.abs(reg.V - V).max() < 1e-8 * diag

    rigid = register_to(V, F, V_suspect=Vs, F_suspect=F[::-1].copy(), allow_affine=False)
    assert rigid.affine is None
    assert rigid.rms > 100 * reg.rms + 1e-3 * diag


def test_anisotropic_after_simplification(maxplanck):
    V, F = maxplanck
    diag = _diag(V)
    A = Rotation.from_euler("y", 20, degrees=True).as_matrix() @ np.diag([1.0, 1.0, 2.0])
    Vs, Fs = _simplify(V @ A.T, F, 0.8)
    reg = register_to(V, F, V_suspect=Vs, F_suspect=Fs)
    assert reg.affine is not None
    err = np.abs(reg.transform(V @ A.T) - V).max()
    assert err < 5e-3 * diag


@pytest.mark.parametrize("axis", [(1, 0, 0), (0, 0, 1), (1, 1, 1)])
def test_plane_crop_30_percent(cow, axis):
    V, F = cow
    diag = _diag(V)
    fwd, inv = _similarity(7, 3.0, diag)
    Vc, Fc, _ = plane_crop(V, F, 0.3, axis)
    reg = register_to(V, F, V_suspect=fwd(Vc), F_suspect=Fc)
    assert np.abs(reg.V - Vc).max() < 1e-9 * diag


def test_plane_crop_50_percent(maxplanck):
    V, F = maxplanck
    diag = _diag(V)
    fwd, _ = _similarity(11, 0.2, diag)
    Vc, Fc, _ = plane_crop(V, F, 0.5, (0, 1, 0))
    reg = register_to(V, F, V_suspect=fwd(Vc), F_suspect=Fc)
    assert np.abs(reg.V - Vc).max() < 1e-9 * diag


def test_strong_simplification(maxplanck):
    V, F = maxplanck
    diag = _diag(V)
    fwd, inv = _similarity(5, 4.0, diag)
    Vs, Fs = _simplify(V, F, 0.9)
    reg = register_to(V, F, V_suspect=fwd(Vs), F_suspect=Fs)
    assert reg.affine is None  # simplification is no stretch
    # the map itself, checked on the original's vertices
    assert np.abs(reg.transform(fwd(V)) - V).max() < 3e-3 * diag
    assert reg.inlier_fraction > 0.95


def test_small_displacement_is_not_absorbed(maxplanck):
    # A watermark-sized (2e-4 of the diagonal), spatially incoherent displacement of an
    # unmoved suspect must leave the map at the identity and not trigger the affine stage.
    V, F = maxplanck
    diag = _diag(V)
    rng = np.random.default_rng(0)
    Vs = V + 2e-4 * diag * rng.choice([-1.0, 1.0], size=(len(V), 1)) * np.ones(3) / np.sqrt(3)
    for Fs in (F, F[::-1].copy()):
        reg = register_to(V, F, V_suspect=Vs, F_suspect=Fs)
        assert reg.affine is None
        assert np.abs(reg.transform(V) - V).max() < 2e-5 * diag


def test_noise_then_similarity(cow):
    V, F = cow
    diag = _diag(V)
    dbar = np.linalg.norm(V - V.mean(0), axis=1).mean()
    rng = np.random.default_rng(2)
    Vn = V + rng.uniform(-1, 1, V.shape) * 0.005 * dbar
    fwd, _ = _similarity(9, 0.5, diag)
    reg = register_to(V, F, V_suspect=fwd(Vn), F_suspect=F[::-1].copy())
    assert reg.affine is None
    assert np.abs(reg.transform(fwd(V)) - V).max() < 1e-3 * diag


def test_seed_reproducible(cow):
    V, F = cow
    Vc, Fc, _ = plane_crop(V, F, 0.3, (0, 1, 0))
    a = register_to(V, F, V_suspect=Vc * 2.0, F_suspect=Fc, seed=4)
    b = register_to(V, F, V_suspect=Vc * 2.0, F_suspect=Fc, seed=4)
    assert np.array_equal(a.V, b.V)


def test_bad_input_raises(cow):
    V, F = cow
    with pytest.raises(MeshError):
        register_to(V, F, V_suspect=V[:, :2], F_suspect=F)
    bad = V.copy()
    bad[0, 0] = np.nan
    with pytest.raises(MeshError):
        register_to(V, F, V_suspect=bad, F_suspect=F)
    with pytest.raises(MeshError):
        register_to(V, F, V_suspect=V, F_suspect=F[:0])
