import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from gtp.superquadric import Superquadric

from .conftest import random_superquadric

seeds = st.integers(min_value=0, max_value=2**31 - 1)


def test_volume_matches_known_solids():
    ellipsoid = Superquadric([1, 1], [0.1, 0.2, 0.3], np.eye(3), [0, 0, 0])
    assert ellipsoid.volume == pytest.approx(4 / 3 * np.pi * 0.1 * 0.2 * 0.3, rel=1e-9)
    # e1 = e2 -> 0 tends to the box [-a, a]^3; e2 = 1, e1 -> 0 to a cylinder.
    box = Superquadric([1e-3, 1e-3], [0.1, 0.2, 0.3], np.eye(3), [0, 0, 0])
    assert box.volume == pytest.approx(8 * 0.1 * 0.2 * 0.3, rel=1e-2)
    cylinder = Superquadric([1e-3, 1.0], [0.1, 0.1, 0.3], np.eye(3), [0, 0, 0])
    assert cylinder.volume == pytest.approx(np.pi * 0.1**2 * 0.6, rel=1e-2)


@settings(max_examples=25, deadline=None)
@given(seeds)
def test_volume_matches_monte_carlo(seed):
    rng = np.random.default_rng(seed)
    sq = random_superquadric(rng)
    local = rng.uniform(-1, 1, size=(200_000, 3)) * sq.scale
    fraction = sq.contains(local @ sq.rotation.T + sq.translation).mean()
    assert sq.volume == pytest.approx(fraction * 8 * np.prod(sq.scale), rel=0.03)


@settings(max_examples=25, deadline=None)
@given(seeds)
def test_sampled_points_lie_on_the_surface(seed):
    rng = np.random.default_rng(seed)
    sq = random_superquadric(rng)
    points = sq.sample_surface(500, rng)
    assert np.allclose(sq.inside_outside(points), 1.0, atol=1e-6)
    assert sq.inside_outside(sq.translation[None])[0] == pytest.approx(0.0)


def test_surface_sampling_is_near_uniform_by_area():
    # On a sphere, the fraction of points above z > 0.5 r is the cap's share of the area: 1/4.
    sphere = Superquadric([1, 1], [1, 1, 1], np.eye(3), [0, 0, 0])
    points = sphere.sample_surface(20_000, np.random.default_rng(0))
    assert (points[:, 2] > 0.5).mean() == pytest.approx(0.25, abs=0.02)


@settings(max_examples=25, deadline=None)
@given(seeds)
def test_relabelled_descriptions_compare_equal(seed):
    rng = np.random.default_rng(seed)
    sq = random_superquadric(rng)
    # Swap x and y (keeping a right-handed frame) and flip the sign of two axes: the same solid.
    swapped = Superquadric(
        sq.shape, sq.scale[[1, 0, 2]], sq.rotation[:, [1, 0, 2]] * [1, 1, -1], sq.translation
    )
    flipped = Superquadric(sq.shape, sq.scale, sq.rotation * [-1, 1, -1], sq.translation)
    assert swapped == sq
    assert flipped == sq
    assert swapped.volume == pytest.approx(sq.volume)
    probe = rng.normal(size=(100, 3)) * sq.scale.max() + sq.translation
    assert np.allclose(swapped.inside_outside(probe), sq.inside_outside(probe))


def test_different_solids_do_not_compare_equal():
    a = Superquadric([0.5, 0.5], [0.1, 0.2, 0.3], np.eye(3), [0, 0, 0])
    assert a != Superquadric([0.5, 0.5], [0.1, 0.2, 0.31], np.eye(3), [0, 0, 0])
    assert a != Superquadric([0.5, 0.6], [0.1, 0.2, 0.3], np.eye(3), [0, 0, 0])
    turned = Rotation.from_euler("z", 0.3).as_matrix()
    assert a != Superquadric([0.5, 0.5], [0.1, 0.2, 0.3], turned, [0, 0, 0])


def test_equal_exponents_make_all_axes_interchangeable():
    a = Superquadric([0.7, 0.7], [0.1, 0.2, 0.3], np.eye(3), [0, 0, 0])
    cyclic = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]], dtype=float)  # part x -> world y, ...
    b = Superquadric([0.7, 0.7], [0.2, 0.3, 0.1], cyclic, [0, 0, 0])
    assert a == b


def test_json_form_round_trips_and_euler_matches_rotation():
    rng = np.random.default_rng(3)
    sq = random_superquadric(rng)
    data = sq.to_dict()
    assert set(data) == {"shape", "scale", "euler", "rotation", "translation"}
    assert all(0 <= angle < 2 * np.pi for angle in data["euler"])
    again = Superquadric.from_dict(data)
    assert np.allclose(again.rotation, sq.rotation) and again == sq
    from_euler = Superquadric.from_dict({k: v for k, v in data.items() if k != "rotation"})
    assert np.allclose(from_euler.rotation, sq.rotation, atol=1e-9)
    assert np.allclose(sq.world_from_part[:3, :3], sq.rotation)
    assert np.allclose(sq.world_from_part[:3, 3], sq.translation)


def test_bad_parameters_say_what_was_expected():
    with pytest.raises(ValueError, match="scale must have shape"):
        Superquadric([1, 1], [1, 1], np.eye(3), [0, 0, 0])
    with pytest.raises(ValueError, match="finite"):
        Superquadric([1, 1], [1, np.nan, 1], np.eye(3), [0, 0, 0])


def test_mesh_of_a_superquadric_is_closed_and_has_its_volume():
    sq = Superquadric(
        [0.6, 0.8],
        [0.05, 0.03, 0.08],
        Rotation.from_euler("xyz", [0.2, 0.4, 0.1]).as_matrix(),
        [0.1, 0.0, -0.2],
    )
    mesh = sq.to_mesh(48)
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(sq.volume, rel=0.02)


@pytest.mark.parametrize(
    ("shape", "scale", "message"),
    [((-0.5, 1.0), (0.1, 0.1, 0.1), "exponents must be positive"), ((1.0, 1.0), (0.1, 0.0, 0.1), "scale")],
)
def test_a_superquadric_without_volume_is_refused(shape, scale, message):
    with pytest.raises(ValueError, match=message):
        Superquadric(shape, scale, np.eye(3), np.zeros(3))
