"""Shared fixtures for the geometry tests: generated objects and the real meshes of examples/meshes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import settings
from scipy.spatial.transform import Rotation

from gtp.catalog import demo_catalog
from gtp.superquadric import Superquadric
from tests.meshes import EXAMPLE_MESHES, example_mesh

# Property tests draw the same examples on every run and machine: a red run is reproducible.
settings.register_profile("gtp", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("gtp")

MESHES = EXAMPLE_MESHES


@pytest.fixture(scope="session")
def catalog():
    return {obj.name: obj for obj in demo_catalog()}


@pytest.fixture(scope="session")
def real_mesh():
    def load(name: str) -> trimesh.Trimesh:
        return trimesh.load(example_mesh(name), force="mesh")

    return load


def random_superquadric(rng: np.random.Generator) -> Superquadric:
    """A superquadric with exponents in the fitting bounds, 2-10 cm scales, in a random pose."""
    return Superquadric(
        rng.uniform(0.15, 1.0, 2),
        rng.uniform(0.02, 0.10, 3),
        Rotation.random(random_state=int(rng.integers(2**31))).as_matrix(),
        rng.uniform(-0.5, 0.5, 3),
    )


def volume_iou(a: Superquadric, b: Superquadric, rng: np.random.Generator, n: int = 200_000) -> float:
    """Monte-Carlo volume IoU of two solids, over a box enclosing both."""
    reach = max(a.scale.max(), b.scale.max()) * 1.8
    lo = np.minimum(a.translation, b.translation) - reach
    hi = np.maximum(a.translation, b.translation) + reach
    points = rng.uniform(lo, hi, size=(n, 3))
    ia, ib = a.contains(points), b.contains(points)
    return float((ia & ib).sum() / max((ia | ib).sum(), 1))


@pytest.fixture(autouse=True)
def _no_stored_hands():
    """gtp's tests see gtp alone: no service's store of users' hands behind gripper and hand names (a
    service made by an earlier test in the same process installs one)."""
    from gtp.gripper import set_named_grippers
    from gtp.hand import set_hand_finder

    set_named_grippers(None)
    set_hand_finder(None)
    yield
