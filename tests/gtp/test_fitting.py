import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from gtp.fitting import fit_superquadric, fit_superquadrics

from .conftest import random_superquadric, volume_iou


def noisy_samples(sq, rng, n=1000, noise=0.01):
    points = sq.sample_surface(n, rng)
    return points + rng.normal(scale=noise * sq.scale.max(), size=points.shape)


def test_recovers_random_superquadrics_from_noisy_points():
    rng = np.random.default_rng(7)
    ious = []
    for _ in range(20):
        truth = random_superquadric(rng)
        result = fit_superquadric(noisy_samples(truth, rng))
        assert result.converged
        ious.append(volume_iou(truth, result.superquadric, rng))
    assert np.median(ious) >= 0.98, ious


@pytest.mark.parametrize("solver", ["lm", "least_squares", "lbfgsb"])
def test_every_solver_reaches_a_close_fit(solver):
    rng = np.random.default_rng(11)
    truth = random_superquadric(rng)
    result = fit_superquadric(noisy_samples(truth, rng), solver=solver)
    assert result.converged
    # A local optimum with z along another axis can hold a few percent of volume IoU.
    assert volume_iou(truth, result.superquadric, rng) > 0.9
    assert result.error < 0.02 * truth.scale.max()


@settings(max_examples=10, deadline=None)
@given(st.integers(min_value=0, max_value=2**31 - 1))
def test_fit_moves_with_the_points(seed):
    rng = np.random.default_rng(seed)
    truth = random_superquadric(rng)
    points = noisy_samples(truth, rng, n=600)
    motion = Rotation.random(random_state=seed).as_matrix()
    shift = rng.uniform(-1, 1, 3)
    first = fit_superquadric(points).superquadric
    moved = fit_superquadric(points @ motion.T + shift).superquadric
    assert np.allclose(np.sort(moved.scale), np.sort(first.scale), rtol=0.02)
    assert moved.volume == pytest.approx(first.volume, rel=0.03)
    assert np.allclose(moved.translation, motion @ first.translation + shift, atol=0.02 * truth.scale.max())
    # The moved fit, moved back, is (nearly) the same solid.
    probe = points + rng.normal(scale=0.2 * truth.scale.max(), size=points.shape)
    inside_first = first.contains(probe)
    inside_moved = moved.contains(probe @ motion.T + shift)
    assert (inside_first == inside_moved).mean() > 0.97


def test_a_fit_that_cannot_be_done_is_a_value_not_an_exception():
    assert not fit_superquadric(np.zeros((5, 3))).converged
    same_point = fit_superquadric(np.ones((100, 3)))
    assert not same_point.converged and same_point.superquadric is None
    with_nan = np.random.default_rng(0).normal(size=(100, 3))
    with_nan[3, 1] = np.nan
    assert not fit_superquadric(with_nan).converged


def test_wrong_input_shape_says_what_was_expected():
    with pytest.raises(ValueError, match=r"shape \(n, 3\), got \(10, 2\)"):
        fit_superquadric(np.zeros((10, 2)))


def test_a_batch_of_fits_equals_the_fits_one_by_one():
    # Segmentation fits its point sets in batches and relies on each result being the set's own fit:
    # sets of different sizes (padded in the batch), an ambiguous-axis set and one that cannot be fitted.
    rng = np.random.default_rng(5)
    sets = [noisy_samples(random_superquadric(rng), rng, n=int(n)) for n in (60, 250, 149)]
    sets.append(rng.normal(size=(200, 3)))  # a blob: its z axis is ambiguous, three frames are tried
    sets.append(np.zeros((5, 3)))
    for retry_poor in (False, True):
        batch = fit_superquadrics(sets, retry_poor=retry_poor)
        for points, together in zip(sets, batch, strict=True):
            alone = fit_superquadric(points, retry_poor=retry_poor)
            assert together.converged == alone.converged and together.n_points == alone.n_points
            if alone.superquadric is None:
                assert together.superquadric is None
                continue
            assert together.error == pytest.approx(alone.error, rel=1e-9)
            for name in ("shape", "scale", "rotation", "translation"):
                a, b = getattr(together.superquadric, name), getattr(alone.superquadric, name)
                assert np.allclose(a, b, rtol=1e-9, atol=1e-12), name
    assert fit_superquadrics([]) == []
