import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from gtp.ranking import SIZE_WEIGHT, combined_distance
from gtp.similarity import (
    D2_BINS,
    N_BYTES,
    bits_distance,
    occupancy_bits,
    part_distance,
    rank_parts,
    shape_distribution,
)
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


# ---- shape_distribution (D2) ---------------------------------------------------------------------
def half_l1(a, b):
    return 0.5 * float(np.abs(a - b).sum())


@settings(max_examples=20, deadline=None)
@given(seeds, st.floats(0.01, 100.0))
def test_shape_distribution_is_a_histogram_blind_to_pose_and_size(seed, factor):
    rng = np.random.default_rng(seed)
    points = random_superquadric(rng).sample_surface(400, rng)
    d2 = shape_distribution(points)
    assert d2.shape == (D2_BINS,) and np.all(d2 >= 0) and d2.sum() == pytest.approx(1.0)
    rotation = Rotation.random(random_state=seed).as_matrix()
    moved = shape_distribution(factor * points @ rotation.T + rng.uniform(-5, 5, 3))
    # Rounding can move a distance that sits on a bin edge by one bin: one pair of 3000, at most.
    assert half_l1(moved, d2) <= 1.0 / 3000 + 1e-12


def test_shape_distribution_tells_a_sphere_from_a_rod_but_not_two_samples_of_one_sphere():
    rng = np.random.default_rng(0)
    sphere = Superquadric([1.0, 1.0], [0.04, 0.04, 0.04], np.eye(3), [0, 0, 0])
    rod = Superquadric([0.2, 1.0], [0.01, 0.01, 0.15], np.eye(3), [0, 0, 0])
    first = shape_distribution(sphere.sample_surface(600, rng))
    second = shape_distribution(sphere.sample_surface(600, rng))
    long = shape_distribution(rod.sample_surface(600, rng))
    # Measured: 0.03 between two samples of the sphere, 0.43 between sphere and rod.
    assert half_l1(first, second) < 0.08
    assert half_l1(first, long) > 0.3
    # A sphere's chords lean long (their density rises with length), a rod's lean short (it falls).
    assert first[D2_BINS // 2 :].sum() > long[D2_BINS // 2 :].sum()


def test_shape_distribution_of_too_few_or_coincident_points_is_flat():
    flat = np.full(D2_BINS, 1.0 / D2_BINS)
    assert np.array_equal(shape_distribution(np.zeros((1, 3))), flat)
    assert np.array_equal(shape_distribution(np.ones((50, 3))), flat)


# ---- combined_distance ---------------------------------------------------------------------------
def described(sq, rng, n=500):
    """(superquadric, its D2 histogram from a fresh surface sample)."""
    return sq, shape_distribution(sq.sample_surface(n, rng))


def combined(a, b):
    (sa, da), (sb, db) = a, b
    return float(combined_distance(np.array([part_distance(sa, sb)]), sa, [sb], da, db[None])[0])


@settings(max_examples=20, deadline=None)
@given(seeds, seeds)
def test_combined_distance_is_zero_to_itself_and_symmetric(seed_a, seed_b):
    rng = np.random.default_rng(seed_a)
    a = described(random_superquadric(rng), rng)
    b = described(random_superquadric(np.random.default_rng(seed_b)), np.random.default_rng(seed_b))
    assert combined(a, a) == 0.0
    assert combined(a, b) == pytest.approx(combined(b, a), abs=1e-12)
    assert combined(a, b) > 0.0


@settings(max_examples=20, deadline=None)
@given(seeds)
def test_combined_distance_ignores_pose_and_grows_with_size_mismatch(seed):
    rng = np.random.default_rng(seed)
    sq, d2 = described(random_superquadric(rng), rng)
    rotation = Rotation.random(random_state=seed).as_matrix()
    moved = Superquadric(sq.shape, sq.scale, rotation @ sq.rotation, rng.uniform(-5, 5, 3))
    assert combined((sq, d2), (moved, d2)) == pytest.approx(0.0, abs=1e-12)
    factors = np.array([1.0, 1.25, 1.6, 2.5, 4.0])
    grown = [
        combined((sq, d2), (Superquadric(sq.shape, f * sq.scale, sq.rotation, sq.translation), d2))
        for f in factors
    ]
    shrunk = [
        combined((sq, d2), (Superquadric(sq.shape, sq.scale / f, sq.rotation, sq.translation), d2))
        for f in factors
    ]
    assert np.all(np.diff(grown) > 0)
    # A copy f times larger is as far as one f times smaller: the size term is |log(size ratio)|.
    assert np.allclose(grown, shrunk, atol=1e-9)
    assert grown[-1] == pytest.approx(SIZE_WEIGHT * np.log(4.0), rel=1e-6)


def test_a_stored_copy_of_the_query_ranks_first_by_combined_distance():
    rng = np.random.default_rng(0)
    stored = [described(random_superquadric(rng), rng) for _ in range(40)]
    bits = np.stack([occupancy_bits(sq) for sq, _ in stored])
    for index in (0, 7, 23, 39):
        query_sq = stored[index][0]
        # The query is the stored solid in another pose, described by its own surface sample.
        rotation = Rotation.random(random_state=index).as_matrix()
        query_sq = Superquadric(query_sq.shape, query_sq.scale, rotation @ query_sq.rotation, [1.0, 2.0, 3.0])
        query_d2 = shape_distribution(query_sq.sample_surface(500, np.random.default_rng(100 + index)))
        volume = bits_distance(bits, occupancy_bits(query_sq))
        distance = combined_distance(
            volume, query_sq, [sq for sq, _ in stored], query_d2, np.stack([d for _, d in stored])
        )
        assert int(np.argmin(distance)) == index
        # Measured: the copy at 0.003-0.006, the nearest other part at 0.03 or more.
        assert distance[index] < 0.5 * np.sort(distance)[1]


@settings(max_examples=40, deadline=None)
@given(seeds, st.integers(1, 40), st.floats(0.0, 0.6))
def test_ranking_is_numpys_bit_count_with_ties_broken_by_index(seed, top_k, share_left_out):
    """The compiled bit count ranks as numpy's bitwise_count does, exact ties and left-out rows too."""
    import gtp.similarity as similarity

    rng = np.random.default_rng(seed)
    pool = rng.integers(0, 256, (int(rng.integers(1, 30)), similarity.N_BYTES), dtype=np.uint8)
    stored = pool[rng.integers(0, len(pool), 2000)]  # many exact ties
    stored[rng.integers(0, 2000, 500), rng.integers(0, similarity.N_BYTES, 500)] ^= 1
    query = (
        stored[int(rng.integers(0, 2000))].copy() if seed % 2 else rng.integers(0, 256, 512, dtype=np.uint8)
    )
    exclude = rng.random(2000) < share_left_out
    full = np.bitwise_count(stored ^ query).sum(axis=1).astype(np.int64)
    full[exclude] = similarity.N_POINTS + 1
    expected = np.lexsort((np.arange(2000), full))[: min(top_k, int((~exclude).sum()))]
    order, distances = rank_parts(query, stored, top_k, exclude)
    assert order.tolist() == expected.tolist()
    assert np.array_equal(distances, full[expected] / similarity.N_POINTS)
