"""The global geodesic shape-distribution descriptor (meshmark.registry.descriptors, issue 6)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from meshmark.registry.descriptors import (
    BLOCKS,
    DESCRIPTOR_LENGTH,
    N_BINS,
    N_ROWS,
    alignment_residual,
    augmented_descriptors,
    descriptor_distance,
    entry_distance,
    shape_descriptor,
)

from .conftest import grid_mesh, load_arrays, shared_mesh


@pytest.fixture(scope="module")
def cow():
    return load_arrays(shared_mesh("cow.obj"))


@pytest.fixture(scope="module")
def cow_descriptor(cow):
    return shape_descriptor(*cow)


def random_similarity(V, seed):
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    return 7.3 * V @ Q.T + rng.uniform(-5, 5, 3)


def test_descriptor_is_a_set_of_normalised_histograms(cow_descriptor):
    assert cow_descriptor.shape == (DESCRIPTOR_LENGTH,)
    assert cow_descriptor.dtype == np.float32
    blocks = cow_descriptor.reshape(len(BLOCKS), N_BINS)
    np.testing.assert_allclose(blocks.sum(axis=1), 1.0, atol=1e-5)
    assert np.all(blocks >= 0)


def test_same_mesh_and_seed_give_the_same_descriptor(cow, cow_descriptor):
    np.testing.assert_array_equal(shape_descriptor(*cow), cow_descriptor)


def test_similarity_transform_and_reordering_barely_move_the_descriptor(cow, cow_descriptor):
    V, F = cow
    rng = np.random.default_rng(3)
    perm = rng.permutation(len(V))
    inverse = np.argsort(perm)
    V2 = random_similarity(V, 1)[perm]
    F2 = inverse[F][rng.permutation(len(F))]
    d_same = descriptor_distance(shape_descriptor(V2, F2), cow_descriptor[None])[0]
    spot = shape_descriptor(*load_arrays(shared_mesh("spot.obj")))
    d_other = descriptor_distance(spot, cow_descriptor[None])[0]
    # d_same is sampling noise of the 96 sources (the grid cells move with the transform):
    # over 20 random transforms d_same / d_other had median 0.39 and max 0.58 (spot is
    # another cow, the nearest shape), so 0.5 failed for some transforms; 0.75 does not.
    assert d_same < 0.75 * d_other


def test_noisy_copy_is_closest_to_its_original(cow, cow_descriptor):
    V, F = cow
    rng = np.random.default_rng(0)
    noisy = V + rng.uniform(-1, 1, V.shape) * 0.003 * np.linalg.norm(V - V.mean(0), axis=1).mean()
    others = [shape_descriptor(*load_arrays(shared_mesh(n)))
              for n in ("spot.obj", "block.off", "beetle.obj")]
    db = np.stack([cow_descriptor, *others])
    assert int(np.argmin(descriptor_distance(shape_descriptor(noisy, F), db))) == 0


def test_triangle_soup_is_welded_like_the_indexed_mesh(cow, cow_descriptor):
    V, F = cow
    soup_V = V[F.ravel()]
    soup_F = np.arange(len(soup_V)).reshape(-1, 3)
    d = descriptor_distance(shape_descriptor(soup_V, soup_F), cow_descriptor[None])[0]
    assert d < 0.02


def test_disconnected_components_give_finite_descriptor():
    V, F = grid_mesh(20)
    V2 = np.concatenate([V, V + [3.0, 0.0, 0.0]])
    F2 = np.concatenate([F, F + len(V)])
    desc = shape_descriptor(V2, F2)
    assert np.all(np.isfinite(desc))
    blocks = desc.reshape(len(BLOCKS), N_BINS)
    np.testing.assert_allclose(blocks.sum(axis=1), 1.0, atol=1e-5)
    # the Euclidean block sees the gap between the parts, the geodesic one does not
    single = shape_descriptor(V, F).reshape(len(BLOCKS), N_BINS)
    assert np.abs(np.cumsum(blocks[1]) - np.cumsum(single[1])).sum() > \
        5 * np.abs(np.cumsum(blocks[0]) - np.cumsum(single[0])).sum()


def test_unreferenced_vertices_are_ignored(cow, cow_descriptor):
    V, F = cow
    V2 = np.concatenate([V, np.full((500, 3), 1e6)])
    np.testing.assert_allclose(shape_descriptor(V2, F), cow_descriptor, atol=1e-6)


def test_mesh_without_faces_is_a_value_error():
    with pytest.raises(ValueError):
        shape_descriptor(np.zeros((4, 3)), np.zeros((0, 3), dtype=np.int64))


def test_cropped_copy_matches_through_the_crop_rows(cow):
    V, F = cow
    rows = augmented_descriptors(V, F)
    assert rows.shape == (N_ROWS, DESCRIPTOR_LENGTH)
    keep = V[:, 0] <= np.quantile(V[:, 0], 0.7)
    cropped = shape_descriptor(V, F[np.all(keep[F], axis=1)])
    whole_only = descriptor_distance(cropped, rows[:1])[0]
    with_crops = entry_distance(cropped, rows[None])[0]
    assert with_crops < whole_only


def test_stanford_bunny_descriptor_takes_under_two_seconds():
    V, F = load_arrays(shared_mesh("stanford-bunny.obj"))
    t = time.perf_counter()
    shape_descriptor(V, F)
    assert time.perf_counter() - t < 2.0


def test_registration_residual_separates_an_attacked_copy_from_another_model(cow):
    V, F = cow
    rng = np.random.default_rng(5)
    keep = V[:, 2] <= np.quantile(V[:, 2], 0.7)  # crop 30 %, then move and reorder
    F_crop = F[np.all(keep[F], axis=1)]
    noisy = V + rng.uniform(-1, 1, V.shape) * 0.002 * np.linalg.norm(V - V.mean(0), axis=1).mean()
    suspect = random_similarity(noisy, 2)
    own = alignment_residual(V, F, V_suspect=suspect, F_suspect=F_crop)
    V_spot, F_spot = load_arrays(shared_mesh("spot.obj"))
    other = alignment_residual(V_spot, F_spot, V_suspect=suspect, F_suspect=F_crop)
    assert own < 0.02 < 0.1 < other


def test_registration_residual_is_zero_for_a_moved_exact_copy(cow):
    V, F = cow
    assert alignment_residual(V, F, V_suspect=random_similarity(V, 4), F_suspect=F) < 1e-6
