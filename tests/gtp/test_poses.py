"""Gripper poses: frame properties, and collision refusals with known answers checked independently."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given
from hypothesis import strategies as st

from gtp.gripper import FRANKA, ROBOTIQ_2F85, Gripper, get_gripper
from gtp.poses import CollisionChecker, choose_poses, poses_from_contacts, roll_angles
from tests.gtp.robot_checks import contacts_between_pads, fcl_gripper_hits, opened_gripper_hits

CUBE = 0.03
ACROSS_X = np.array([[[-CUBE / 2, 0.0, 0.0], [CUBE / 2, 0.0, 0.0]]])


def plate(z_centre: float) -> trimesh.Trimesh:
    return trimesh.creation.box(
        (0.3, 0.3, 0.005), trimesh.transformations.translation_matrix([0, 0, z_centre])
    )


def cube_with(*others: trimesh.Trimesh) -> trimesh.Trimesh:
    return trimesh.util.concatenate([trimesh.creation.box((CUBE, CUBE, CUBE)), *others])


@given(
    st.lists(st.floats(-0.02, 0.02), min_size=6, max_size=6),  # widths within the opening
    st.integers(1, 24),
)
def test_pose_x_runs_through_both_contacts_centre_at_midpoint(coords, r):
    contacts = np.asarray(coords).reshape(1, 2, 3)
    width = np.linalg.norm(contacts[0, 1] - contacts[0, 0])
    if width < 1e-4:
        return
    poses = poses_from_contacts(contacts, FRANKA.centre_depth, roll_angles(r))[0]  # (r, 4, 4)
    rotation = poses[:, :3, :3]
    np.testing.assert_allclose(
        np.einsum("rji,rjk->rik", rotation, rotation), np.tile(np.eye(3), (r, 1, 1)), atol=1e-9
    )
    np.testing.assert_allclose(np.linalg.det(rotation), 1.0, atol=1e-9)
    np.testing.assert_allclose(
        poses[:, :3, 0], np.tile((contacts[0, 1] - contacts[0, 0]) / width, (r, 1)), atol=1e-9
    )
    centre = poses[:, :3, 3] + FRANKA.centre_depth * poses[:, :3, 2]
    np.testing.assert_allclose(centre, np.tile(contacts[0].mean(axis=0), (r, 1)), atol=1e-12)
    for pose in poses:
        assert contacts_between_pads(FRANKA, pose, contacts[0], atol=1e-9)


def test_box_grasped_across_faces_keeps_the_face_normal_as_x():
    mesh = trimesh.creation.box((CUBE, CUBE, CUBE))
    choice = choose_poses(CollisionChecker(mesh), FRANKA, ACROSS_X)
    assert choice.collision_free[0] and choice.free_rolls[0] == 16
    np.testing.assert_allclose(choice.pose[0, :3, 0], [1.0, 0.0, 0.0], atol=1e-12)
    assert abs(choice.approach[0] @ [1.0, 0.0, 0.0]) < 1e-12
    assert choice.clearance[0] > 0
    assert not opened_gripper_hits(mesh, FRANKA, choice.pose[0])


@pytest.mark.parametrize("gripper", [FRANKA, ROBOTIQ_2F85], ids=lambda g: g.name)
def test_palm_that_would_hit_a_wall_is_refused(gripper):
    # A plate 15 mm below the cube: only approaches from the open side (from above, z pointing down) survive.
    mesh = cube_with(plate(-CUBE / 2 - 0.015 - 0.0025))
    checker = CollisionChecker(mesh)
    choice = choose_poses(checker, gripper, ACROSS_X)
    assert choice.collision_free[0] and 0 < choice.free_rolls[0] < 16
    assert choice.approach[0, 2] < -0.5
    assert not opened_gripper_hits(mesh, gripper, choice.pose[0])
    # Every refused roll really hits, and an approach from the plate's side is among them.
    poses = poses_from_contacts(ACROSS_X, gripper.centre_depth, roll_angles(16))[0]
    hits = checker.collides(gripper, poses)
    assert hits.sum() == 16 - choice.free_rolls[0]
    assert all(opened_gripper_hits(mesh, gripper, p) for p in poses[hits])
    assert any(p[2, 2] > 0.9 for p in poses[hits])


def test_cube_between_two_walls_has_no_approach():
    mesh = cube_with(plate(-0.0325), plate(0.0325))
    choice = choose_poses(CollisionChecker(mesh), FRANKA, ACROSS_X)
    assert not choice.collision_free[0] and choice.free_rolls[0] == 0
    poses = poses_from_contacts(ACROSS_X, FRANKA.centre_depth, roll_angles(16))[0]
    assert all(opened_gripper_hits(mesh, FRANKA, p) for p in poses)


def slim_gripper(finger_thickness: float) -> Gripper:
    return Gripper(
        name="slim",
        max_opening=0.014,
        finger_thickness=finger_thickness,
        finger_width=0.01,
        finger_z=(0.04, 0.09),
        palm_min=(-0.01, -0.01, 0.0),
        palm_max=(0.01, 0.01, 0.035),
        centre_depth=0.08,
    )


def mug_wall_and_handle() -> trimesh.Trimesh:
    """A mug body (x <= 0.015) and a 10 mm handle bar at x = 0.03 ... 0.04: a 15 mm gap between."""
    body = trimesh.creation.box(bounds=[[-0.05, -0.05, -0.06], [0.015, 0.05, 0.06]])
    bar = trimesh.creation.box(bounds=[[0.03, -0.01, -0.04], [0.04, 0.01, 0.04]])
    return trimesh.util.concatenate([body, bar])


def test_fingers_too_thick_for_the_handle_gap_are_refused():
    mesh = mug_wall_and_handle()
    checker = CollisionChecker(mesh)
    across_bar = np.array([[[0.03, 0.0, 0.0], [0.04, 0.0, 0.0]]])
    thin, thick = slim_gripper(0.004), slim_gripper(0.02)
    ok = choose_poses(checker, thin, across_bar)
    refused = choose_poses(checker, thick, across_bar)
    assert ok.collision_free[0] and not refused.collision_free[0]
    assert not opened_gripper_hits(mesh, thin, ok.pose[0])
    poses = poses_from_contacts(across_bar, thick.centre_depth, roll_angles(16))[0]
    assert all(opened_gripper_hits(mesh, thick, p) for p in poses)
    # The presets open far wider than the gap, so a finger lands inside the body: refused too.
    for gripper in (FRANKA, ROBOTIQ_2F85):
        assert not choose_poses(checker, gripper, across_bar).collision_free[0]


def test_finger_buried_in_material_counts_as_collision():
    # A slab so large the opened franka finger sits wholly inside it, touching no triangle.
    slab = trimesh.creation.box(bounds=[[-0.5, -0.5, -0.5], [-0.005, 0.5, 0.5]])
    contacts = np.array([[[-0.005, 0.0, 0.0], [0.005, 0.0, 0.0]]])
    pose = poses_from_contacts(contacts, FRANKA.centre_depth, roll_angles(1))[0]
    assert CollisionChecker(slab).collides(FRANKA, pose)[0]
    assert opened_gripper_hits(slab, FRANKA, pose[0])


def test_wider_than_the_opening_is_refused():
    mesh = trimesh.creation.box((0.1, 0.02, 0.02))
    contacts = np.array([[[-0.05, 0.0, 0.0], [0.05, 0.0, 0.0]]])
    assert not choose_poses(CollisionChecker(mesh), FRANKA, contacts).collision_free[0]


@pytest.mark.parametrize("margin", [0.0, 0.005])
def test_screened_collision_checks_agree_with_fcl_on_every_box(margin):
    # Poses scattered around and through a bent tube (open, so fcl's triangle test is the whole answer):
    # the grid pre-screen may only skip boxes fcl would call free.
    mesh = trimesh.creation.annulus(r_min=0.02, r_max=0.03, height=0.12, sections=24)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(0.4, [1, 0, 0]))
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces[: len(mesh.faces) - 48], process=False)
    rng = np.random.default_rng(3)
    gripper = get_gripper("robotiq-2f85")
    contacts = rng.uniform(-0.12, 0.12, size=(150, 2, 3))
    poses = poses_from_contacts(contacts, gripper.centre_depth, roll_angles(4)).reshape(-1, 4, 4)
    checker = CollisionChecker(mesh)
    assert not mesh.is_watertight
    expected = fcl_gripper_hits(mesh, gripper, poses, margin)
    assert 0.1 < expected.mean() < 0.9  # both answers occur
    np.testing.assert_array_equal(checker.collides(gripper, poses, margin=margin), expected)


def test_chosen_roll_is_the_one_the_full_clearance_ladder_picks():
    # Reference: every free roll's clearance from the whole ladder, scored as choose_poses documents
    # (clearance level first, then the free arc, first roll on ties).
    from gtp import tol
    from gtp.poses import _free_arc

    mesh = trimesh.util.concatenate([trimesh.creation.box((0.03, 0.03, 0.12)), plate(-0.075)])
    rng = np.random.default_rng(5)
    x = rng.uniform(-0.025, 0.025, size=60)
    z = rng.uniform(-0.05, 0.05, size=60)
    contacts = np.stack([np.stack([-0.015 + 0 * x, x, z], 1), np.stack([0.015 + 0 * x, x, z], 1)], 1)
    gripper, rolls = get_gripper("robotiq-2f85"), 16
    checker = CollisionChecker(mesh)
    choice = choose_poses(checker, gripper, contacts, rolls=rolls)
    poses = poses_from_contacts(contacts, gripper.centre_depth, roll_angles(rolls))
    free = ~checker.collides(gripper, poses.reshape(-1, 4, 4)).reshape(-1, rolls)
    clearance = np.full(free.shape, -1.0)
    clearance[free] = checker.clearance(gripper, poses[free])
    levels = np.searchsorted(np.array([0.0, *tol.CLEARANCE_LEVELS]), clearance)
    best = np.argmax(np.where(free, levels * (rolls + 1) + _free_arc(free), -1), axis=1)
    assert len(set(np.round(clearance[free], 4))) >= 3  # the ladder matters here
    np.testing.assert_array_equal(choice.pose, poses[np.arange(len(contacts)), best])
    np.testing.assert_array_equal(choice.clearance, clearance[np.arange(len(contacts)), best])
