import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from gtp.grasps import assign_grasps, grasp_quality, plan_grasps, plan_part_grasps
from gtp.segmentation import segment_mesh


def independent_check(mesh: trimesh.Trimesh, contacts, normals, quality, gripper_width, mu, inside=0.99):
    """Validity of grasps checked without gtp's own ray code: trimesh's closest-point queries,
    its containment test, and the quality formula written out again from the API contract.

    inside: the share of grasps whose segment must test inside throughout; trimesh's parity test
    misreads points where a scan's shells overlap, so real meshes get some slack.
    """
    k = len(contacts)
    flat = contacts.reshape(-1, 3)
    closest, distance, faces = trimesh.proximity.closest_point(mesh, flat)
    scale = np.linalg.norm(mesh.extents)
    assert distance.max() < 1e-6 * scale, "a contact is off the surface"
    width = np.linalg.norm(contacts[:, 1] - contacts[:, 0], axis=1)
    assert np.all(width > 0) and np.all(width <= gripper_width + 1e-12)
    # Normals reported are unit and outward (they agree with the face the contact lies on).
    assert np.allclose(np.linalg.norm(normals, axis=2), 1.0)
    agree = np.einsum("nd,nd->n", normals.reshape(-1, 3), mesh.face_normals[faces])
    assert np.all(agree > 0.99)
    # The segment between the jaws runs through material.
    t = np.linspace(0.05, 0.95, 9)
    along = contacts[:, :1] + t[None, :, None] * (contacts[:, 1:] - contacts[:, :1])  # (k, 9, 3)
    assert mesh.contains(along.reshape(-1, 3)).reshape(k, 9).all(axis=1).mean() >= inside
    u = (contacts[:, 1] - contacts[:, 0]) / width[:, None]
    a1 = np.arccos(np.clip(np.sum(u * -normals[:, 0], axis=1), -1, 1))
    a2 = np.arccos(np.clip(np.sum(u * normals[:, 1], axis=1), -1, 1))
    expected = np.maximum(0, 1 - np.maximum(a1, a2) / np.arctan(mu))
    assert np.allclose(quality, expected, atol=1e-9)
    assert np.all(quality > 0)


def test_quality_is_one_for_antipodal_and_zero_outside_the_cone():
    contacts = np.array([[[0, 0, 0], [0.05, 0, 0]]] * 3, dtype=float)
    normals = np.array(
        [
            [[-1, 0, 0], [1, 0, 0]],  # perfectly antipodal
            [[-1, 0, 0], [np.cos(0.6), np.sin(0.6), 0]],  # jaw 2 tilted 0.6 rad > atan(0.5)
            [[-1, 0, 0], [np.cos(0.2), np.sin(0.2), 0]],
        ]
    )
    q = grasp_quality(contacts, normals, mu=0.5)
    assert q[0] == pytest.approx(1.0)
    assert q[1] == 0.0
    assert q[2] == pytest.approx(1 - 0.2 / np.arctan(0.5))


def tilted(axes, angles, rng):
    """(k, 3) unit vectors at the given (k,) angles from (k, 3) unit axes, about random perpendiculars."""
    side = np.cross(axes, rng.normal(size=axes.shape))
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    return np.cos(angles)[:, None] * axes + np.sin(angles)[:, None] * side


def jaw_pairs(rng, k, angle1, angle2):
    """k grasps whose jaw normals sit at angle1 and angle2 (k,) from their ideal (antipodal) directions."""
    c1 = rng.normal(size=(k, 3))
    u = rng.normal(size=(k, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    c2 = c1 + rng.uniform(0.001, 0.2, (k, 1)) * u
    normals = np.stack((-tilted(u, angle1, rng), tilted(u, angle2, rng)), axis=1)
    return np.stack((c1, c2), axis=1), normals


seeds = st.integers(0, 2**31 - 1)
frictions = st.floats(0.05, 2.0)


@settings(max_examples=30, deadline=None)
@given(seeds, frictions)
def test_quality_ignores_rigid_motion_scale_and_which_jaw_is_first(seed, mu):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    cone = np.arctan(mu)
    contacts, normals = jaw_pairs(rng, 20, rng.uniform(0, 1.5 * cone, 20), rng.uniform(0, 1.5 * cone, 20))
    q = grasp_quality(contacts, normals, mu)
    rotation = Rotation.random(random_state=seed).as_matrix()
    moved = grasp_quality(contacts @ rotation.T + rng.uniform(-1, 1, 3), normals @ rotation.T, mu)
    scaled = grasp_quality(3.7 * contacts, normals, mu)
    swapped = grasp_quality(contacts[:, ::-1], normals[:, ::-1], mu)
    assert np.allclose(moved, q, atol=1e-7)
    assert np.allclose(scaled, q, atol=1e-7)
    assert np.allclose(swapped, q, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(seeds, frictions)
def test_quality_falls_with_the_worse_jaws_angle_and_is_zero_outside_the_cone(seed, mu):
    rng = np.random.default_rng(seed)
    cone = np.arctan(mu)
    k = 40
    angle1 = rng.uniform(0, 0.5 * cone, k)
    # Jaw 2 at increasing angles, from inside its friction cone to well outside it.
    angle2 = np.sort(rng.uniform(0, min(2.0 * cone, 0.5 * np.pi), k))
    c1 = np.zeros((k, 3))
    u = np.tile([[0.0, 0.0, 1.0]], (k, 1))
    side = np.tile([[1.0, 0.0, 0.0]], (k, 1))
    normals = np.stack(
        (
            -(np.cos(angle1)[:, None] * u + np.sin(angle1)[:, None] * np.array([[0.0, 1.0, 0.0]])),
            np.cos(angle2)[:, None] * u + np.sin(angle2)[:, None] * side,
        ),
        axis=1,
    )
    contacts = np.stack((c1, c1 + 0.05 * u), axis=1)
    q = grasp_quality(contacts, normals, mu)
    worst = np.maximum(angle1, angle2)
    expected = np.clip(1 - worst / cone, 0, 1)
    assert np.allclose(q, expected, atol=1e-7)
    # Monotone: among grasps whose jaw 2 is the worse jaw, a larger angle never scores higher.
    worse = angle2 >= angle1
    assert np.all(np.diff(q[worse]) <= 1e-12)
    # Zero exactly when a contact leaves its friction cone, positive while both are inside.
    assert np.all(q[worst > cone + 1e-9] == 0.0)
    assert np.all(q[worst < cone - 1e-6] > 0.0)
    # Either jaw out of its cone is enough.
    out1 = grasp_quality(*jaw_pairs(rng, k, rng.uniform(1.01, 1.5, k) * cone, np.zeros(k)), mu)
    assert np.all(out1 == 0.0)


@pytest.mark.parametrize("name", ["bottle", "mug", "ring torus", "screwdriver"])
def test_planned_grasps_pass_an_independent_validity_check(catalog, name):
    mesh = catalog[name].mesh
    result = plan_grasps(mesh, 40, gripper_width=0.085, mu=0.5, rng=np.random.default_rng(1))
    assert len(result.grasps) == 40
    assert result.attempted >= 40
    g = result.grasps
    independent_check(mesh, g.contacts, g.normals, g.quality, 0.085, 0.5)
    assert np.all(np.diff(g.quality) <= 0), "best quality first"
    assert g.quality.mean() > 0.9


def test_a_narrow_gripper_only_gets_grasps_that_fit(catalog):
    mesh = catalog["bottle"].mesh  # 7 cm body, 2.6 cm neck
    result = plan_grasps(mesh, 20, gripper_width=0.03, mu=0.5, rng=np.random.default_rng(2))
    assert len(result.grasps) > 0
    assert np.all(result.grasps.width <= 0.03)


def test_part_grasps_hold_both_contacts_on_their_part(catalog):
    obj = catalog["screwdriver"]
    seg = segment_mesh(obj.mesh, seed=0)
    per_part = plan_part_grasps(obj.mesh, seg.face_labels, 16, rng=np.random.default_rng(0))
    assert len(per_part) == len(seg.parts)
    for index, grasps in enumerate(per_part):
        assert 0 < len(grasps) <= 16
        assert np.all(seg.face_labels[grasps.faces] == index)
        assert np.all(assign_grasps(grasps, seg.face_labels) == index)
        independent_check(obj.mesh, grasps.contacts, grasps.normals, grasps.quality, 0.085, 0.5)


def test_grasps_on_a_real_scan_are_valid(real_mesh):
    mesh = real_mesh("wt_nut_screwdriver")
    result = plan_grasps(mesh, 30, rng=np.random.default_rng(0))
    assert len(result.grasps) == 30
    g = result.grasps
    # Its handle and shaft are two closed shells that overlap, where trimesh's parity test errs.
    independent_check(mesh, g.contacts, g.normals, g.quality, 0.085, 0.5, inside=0.9)
