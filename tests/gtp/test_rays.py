"""The surface sample drawn from bare arrays (gtp.rays.sample_arrays) is the one sample_surface draws
from the Trimesh, bit for bit: stored parts name their points in it (service.store.packing)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from gtp.rays import sample_arrays, sample_surface, triangle_areas


def _same_sample(mesh: trimesh.Trimesh, seed: int) -> bool:
    drawn, _ = sample_surface(mesh, 3000, np.random.default_rng(seed))
    again = sample_arrays(
        np.asarray(mesh.vertices), np.asarray(mesh.faces), 3000, np.random.default_rng(seed)
    )
    return drawn.tobytes() == again.tobytes()


def test_areas_are_trimeshs_bit_for_bit(catalog) -> None:
    for obj in catalog.values():
        assert triangle_areas(np.asarray(obj.mesh.triangles)).tobytes() == obj.mesh.area_faces.tobytes()


@pytest.mark.parametrize("seed", [0, 7])
def test_the_sample_of_bare_arrays_is_sample_surfaces(catalog, seed: int) -> None:
    for obj in catalog.values():
        assert _same_sample(obj.mesh, seed), obj.name


@pytest.mark.parametrize("name", ["objsim_teapot", "wt_nut_screwdriver", "gz_saucepan"])
def test_the_sample_of_a_real_mesh_is_sample_surfaces(real_mesh, name: str) -> None:
    assert _same_sample(real_mesh(name), 0)
