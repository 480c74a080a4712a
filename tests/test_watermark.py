import numpy as np
import pytest

import meshmark
from meshmark import KeyMismatchError, MeshError, PayloadError
from meshmark.mesh import referenced_mask, vertex_normals
from meshmark.schemes import SCHEMES


@pytest.mark.parametrize("scheme", sorted(SCHEMES))
def test_every_scheme_recovers_every_bit_from_an_unattacked_copy(cow, scheme):
    V, F = cow
    V_w, key = meshmark.embed(V, F, seed=11, scheme=scheme)
    r = meshmark.verify(V, F, V_w, F, key)
    assert r.present and r.correlation == 1.0 and r.bit_errors == 0
    assert r.false_positive_probability == pytest.approx(2.0**-32)


@pytest.mark.parametrize("scheme", sorted(SCHEMES))
def test_original_and_other_key_read_absent(cow, scheme):
    V, F = cow
    V_w, key = meshmark.embed(V, F, seed=11, scheme=scheme)
    V_other, _ = meshmark.embed(V, F, seed=12, scheme=scheme)
    assert not meshmark.verify(V, F, V, F, key).present
    assert not meshmark.verify(V, F, V_other, F, key).present


def test_embedding_is_deterministic_for_a_seed_and_differs_across_seeds(grid):
    V, F = grid
    a, ka = meshmark.embed(V, F, seed=1, patch_size=200)
    b, kb = meshmark.embed(V, F, seed=1, patch_size=200)
    c, _ = meshmark.embed(V, F, seed=2, patch_size=200)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ka.labels, kb.labels)
    assert not np.allclose(a, c)


def test_strength_is_relative_to_the_bounding_box_diagonal(grid):
    V, F = grid
    _, k1 = meshmark.embed(V, F, seed=1, strength=1e-3, patch_size=200)
    _, k2 = meshmark.embed(V * 10.0, F, seed=1, strength=1e-3, patch_size=200)
    assert k2.alpha == pytest.approx(10.0 * k1.alpha)


def test_displacement_scales_linearly_with_strength(grid):
    V, F = grid
    a, _ = meshmark.embed(V, F, seed=1, strength=1e-3, patch_size=200)
    b, _ = meshmark.embed(V, F, seed=1, strength=2e-3, patch_size=200)
    np.testing.assert_allclose(b - V, 2.0 * (a - V), atol=1e-14)


def test_unreferenced_vertices_stay_untouched_and_out_of_the_partition(grid):
    V, F = grid
    V2 = np.vstack([V, [[5.0, 5.0, 5.0], [6.0, 6.0, 6.0]]])
    V_w, key = meshmark.embed(V2, F, seed=4, patch_size=200)
    np.testing.assert_array_equal(V_w[-2:], V2[-2:])
    assert (key.labels[-2:] == -1).all()
    assert (key.labels[referenced_mask(F, len(V2))] >= 0).all()
    assert meshmark.verify(V2, F, V_w, F, key).correlation == 1.0


def test_too_small_mesh_for_the_payload_is_a_payload_error():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    F = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])
    with pytest.raises(PayloadError, match="too small"):
        meshmark.embed(V, F, bits=32)


def test_nan_coordinates_are_a_mesh_error(grid):
    V, F = grid
    V = V.copy()
    V[5, 1] = np.nan
    with pytest.raises(MeshError, match="NaN"):
        meshmark.embed(V, F)


def test_key_of_another_mesh_is_a_key_mismatch(cow, grid):
    V, F = grid
    _, key = meshmark.embed(V, F, seed=1, patch_size=200)
    Vc, Fc = cow
    with pytest.raises(KeyMismatchError, match="wrong original"):
        meshmark.verify(Vc, Fc, Vc, Fc, key)
    # same vertex count and connectivity, other geometry
    with pytest.raises(KeyMismatchError, match="geometry"):
        meshmark.verify(V * 1.5, F, V, F, key)


def test_progress_is_reported_once_per_sub_mesh(grid):
    V, F = grid
    calls = []
    _, key = meshmark.embed(V, F, seed=1, patch_size=200,
                            progress=lambda d, t: calls.append((d, t)))
    assert calls == [(i + 1, key.n_patches) for i in range(key.n_patches)]


def test_verify_result_to_dict_has_the_cli_fields(cow):
    V, F = cow
    V_w, key = meshmark.embed(V, F, seed=2)
    d = meshmark.verify(V, F, V_w, F, key).to_dict()
    for name in ("present", "correlation", "threshold", "bits", "bit_errors",
                 "false_positive_probability", "message"):
        assert name in d
    assert d["bits"] == 32 and d["present"] is True


def test_similarity_and_anisotropic_pose_with_same_connectivity_are_undone(cow):
    V, F = cow
    V_w, key = meshmark.embed(V, F, seed=5)
    th = np.deg2rad(20.0)
    R = np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]])
    aniso = (V_w * [1.0, 1.0, 2.0]) @ R.T + [0.3, -1.0, 2.0]
    sim = 3.7 * V_w @ R + [10.0, 0, 0]
    for Vs in (aniso, sim):
        r = meshmark.verify(V, F, Vs, F, key)
        assert r.correlation == 1.0, r.registration


def test_adaptive_strength_keeps_total_distortion_and_verifies(cow):
    V, F = cow
    V_u, _ = meshmark.embed(V, F, seed=9)
    V_a, key = meshmark.embed(V, F, seed=9, adaptive=True)
    assert key.adaptive is not None and np.ptp(key.adaptive) > 0.01
    sizes = np.bincount(key.labels[key.labels >= 0])
    assert (sizes * key.adaptive**2).sum() == pytest.approx(sizes.sum())
    assert not np.allclose(V_a, V_u)
    back = meshmark.Key.from_json(key.to_json())
    assert meshmark.verify(V, F, V_a, F, back).correlation == 1.0


def _normal_and_tangential_rms(V, F, V_w):
    N = vertex_normals(V, F)
    D = V_w - V
    normal = (D * N).sum(axis=1)
    tangential = D - normal[:, None] * N
    return np.sqrt((normal ** 2).mean()), np.sqrt((tangential ** 2).sum(axis=1).mean())


def test_meshmark_mark_has_a_tangential_part_of_the_requested_rms(cow):
    V, F = cow
    V_w, key = meshmark.embed(V, F, seed=5)
    n_rms, t_rms = _normal_and_tangential_rms(V, F, V_w)
    assert key.tangent > 0
    # the band field and |τ| vary independently over the mesh, so the ratio is near,
    # not at, the target
    assert t_rms / n_rms == pytest.approx(meshmark.DEFAULT_TANGENT, rel=0.25)
    V0, key0 = meshmark.embed(V, F, seed=5, tangent=0.0)
    n0, t0 = _normal_and_tangential_rms(V, F, V0)
    assert key0.tangent == 0.0 and t0 < 1e-12 * n0
    np.testing.assert_allclose(n0, n_rms, rtol=1e-12)  # the normal part is unchanged


def test_tangential_channel_lowers_bit_errors_under_gaussian_noise(cow):
    from meshmark.evaluation.attacks import gaussian_noise

    V, F = cow
    errors = {}
    for tangent in (0.0, meshmark.DEFAULT_TANGENT):
        V_w, key = meshmark.embed(V, F, seed=5, tangent=tangent)
        errors[tangent] = sum(
            meshmark.verify(V, F, *gaussian_noise(V_w, F, 0.0095, seed=s), key).bit_errors
            for s in range(4))
    # three times the precision in theory (σ² / 3); ask for a clear margin
    assert errors[meshmark.DEFAULT_TANGENT] < 0.7 * errors[0.0]


def test_tangent_is_refused_for_the_xyz_schemes_and_when_negative(cow):
    V, F = cow
    with pytest.raises(meshmark.MeshmarkError, match="tangent"):
        meshmark.embed(V, F, seed=5, scheme="paper", tangent=1.0)
    with pytest.raises(meshmark.MeshmarkError, match="tangent"):
        meshmark.embed(V, F, seed=5, tangent=-1.0)
