import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from gtp.similarity import N_BYTES, occupancy_bits, part_distance, rank_parts
from gtp.superquadric import Superquadric

from .conftest import random_superquadric

seeds = st.integers(min_value=0, max_value=2**31 - 1)


@settings(max_examples=40, deadline=None)
@given(seeds)
def test_distance_to_itself_is_zero(seed):
    sq = random_superquadric(np.random.default_rng(seed))
    assert part_distance(sq, sq) == 0.0


@settings(max_examples=40, deadline=None)
@given(seeds, seeds)
def test_distance_is_symmetric_and_bounded(seed_a, seed_b):
    a = random_superquadric(np.random.default_rng(seed_a))
    b = random_superquadric(np.random.default_rng(seed_b))
    d = part_distance(a, b)
    assert d == part_distance(b, a)
    assert 0.0 <= d <= 1.0


@settings(max_examples=40, deadline=None)
@given(seeds)
def test_distance_ignores_pose_size_and_axis_labels(seed):
    rng = np.random.default_rng(seed)
    sq = random_superquadric(rng)
    moved = Superquadric(
        sq.shape, sq.scale * 3.0, Rotation.random(random_state=seed).as_matrix(), rng.uniform(-5, 5, 3)
    )
    relabelled = Superquadric(
        sq.shape, sq.scale[[1, 0, 2]], sq.rotation[:, [1, 0, 2]] * [1, 1, -1], sq.translation
    )
    assert np.array_equal(occupancy_bits(moved), occupancy_bits(sq))
    assert np.array_equal(occupancy_bits(relabelled), occupancy_bits(sq))


def test_similar_shapes_are_nearer_than_different_ones():
    cylinder = Superquadric([0.1, 1.0], [0.02, 0.02, 0.10], np.eye(3), [0, 0, 0])
    thinner = Superquadric([0.15, 1.0], [0.017, 0.017, 0.10], np.eye(3), [0, 0, 0])
    sphere = Superquadric([1.0, 1.0], [0.05, 0.05, 0.05], np.eye(3), [0, 0, 0])
    plate = Superquadric([0.1, 0.1], [0.05, 0.05, 0.005], np.eye(3), [0, 0, 0])
    assert part_distance(cylinder, thinner) < part_distance(cylinder, sphere)
    assert part_distance(cylinder, thinner) < part_distance(cylinder, plate)


def test_ranking_puts_the_same_solid_first_and_breaks_ties_by_index():
    rng = np.random.default_rng(0)
    parts = [random_superquadric(rng) for _ in range(50)]
    stored = np.stack([occupancy_bits(p) for p in parts])
    stored = np.concatenate([stored, stored[17:18]])  # index 50 duplicates 17
    idx, dist = rank_parts(occupancy_bits(parts[17]), stored, 3)
    assert list(idx[:2]) == [17, 50]
    assert dist[0] == dist[1] == 0.0 and dist[2] > 0
    assert np.all(np.diff(dist) >= 0)
    brute = [part_distance(parts[17], p) for p in parts]
    assert dist[2] == pytest.approx(sorted(brute)[1])


def test_ranking_small_or_empty_stores_and_bad_shapes():
    q = np.zeros(N_BYTES, dtype=np.uint8)
    idx, dist = rank_parts(q, np.zeros((0, N_BYTES), dtype=np.uint8), 3)
    assert len(idx) == 0 and len(dist) == 0
    idx, _ = rank_parts(q, np.zeros((2, N_BYTES), dtype=np.uint8), 5)
    assert list(idx) == [0, 1]
    with pytest.raises(ValueError, match="expected query"):
        rank_parts(q[:10], np.zeros((2, N_BYTES), dtype=np.uint8), 1)
