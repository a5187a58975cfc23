"""Gripper poses: frame properties, and collision refusals with known answers checked independently."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given
from hypothesis import strategies as st

from gtp.gripper import FRANKA, ROBOTIQ_2F85, Gripper, get_gripper
from gtp.hand import hand_of
from gtp.poses import CollisionChecker, choose_poses, poses_from_contacts, roll_angles
from tests.gtp.robot_checks import sweep_hits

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


def test_box_grasped_across_faces_keeps_the_face_normal_as_x():
    mesh = trimesh.creation.box((CUBE, CUBE, CUBE))
    choice = choose_poses(CollisionChecker(mesh), FRANKA, ACROSS_X)
    assert choice.collision_free[0] and choice.free_rolls[0] == 16
    np.testing.assert_allclose(choice.pose[0, :3, 0], [1.0, 0.0, 0.0], atol=1e-12)
    assert abs(choice.approach[0] @ [1.0, 0.0, 0.0]) < 1e-12
    assert not sweep_hits(mesh, FRANKA, choice.pose[0], CUBE)


def rolled(gripper: Gripper, contacts: np.ndarray, rolls: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """The poses choose_poses tries for one pair, and the joint value of the pair's width."""
    hand = hand_of(gripper)
    width = float(np.linalg.norm(contacts[0, 1] - contacts[0, 0]))
    poses = poses_from_contacts(contacts, hand.tcp_depth(width), roll_angles(rolls))[0]
    return poses, np.full(rolls, hand.q_of_width(width))


@pytest.mark.parametrize("gripper", [FRANKA, ROBOTIQ_2F85], ids=lambda g: g.name)
def test_palm_that_would_hit_a_wall_is_refused(gripper):
    # A plate 15 mm below the cube: only approaches from the open side (from above, z pointing down) survive.
    mesh = cube_with(plate(-CUBE / 2 - 0.015 - 0.0025))
    checker = CollisionChecker(mesh)
    choice = choose_poses(checker, gripper, ACROSS_X)
    assert choice.collision_free[0] and 0 < choice.free_rolls[0] < 16
    assert choice.approach[0, 2] < -0.5
    assert not sweep_hits(mesh, gripper, choice.pose[0], CUBE)
    # Every roll the fine fcl sweep finds colliding is refused, and an approach from the plate's side is
    # among them.
    poses, q = rolled(gripper, ACROSS_X)
    hits = checker.collides(gripper, poses, q)
    reference = np.array([sweep_hits(mesh, gripper, p, CUBE) for p in poses])
    assert not (reference & ~hits).any()
    assert any(p[2, 2] > 0.9 for p in poses[hits])


def test_cube_between_two_walls_has_no_approach():
    mesh = cube_with(plate(-0.0325), plate(0.0325))
    choice = choose_poses(CollisionChecker(mesh), FRANKA, ACROSS_X)
    assert not choice.collision_free[0] and choice.free_rolls[0] == 0
    poses, _ = rolled(FRANKA, ACROSS_X)
    assert all(sweep_hits(mesh, FRANKA, p, CUBE) for p in poses)


def slim_gripper(finger_thickness: float) -> Gripper:
    return Gripper(
        name="slim",
        max_opening=0.016,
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
    thin, thick = slim_gripper(0.002), slim_gripper(0.02)
    ok = choose_poses(checker, thin, across_bar)
    refused = choose_poses(checker, thick, across_bar)
    assert ok.collision_free[0] and not refused.collision_free[0]
    assert not sweep_hits(mesh, thin, ok.pose[0], 0.01)
    poses, _ = rolled(thick, across_bar)
    assert all(sweep_hits(mesh, thick, p, 0.01) for p in poses)
    # The presets open far wider than the gap, so a finger lands inside the body: refused too.
    for gripper in (FRANKA, ROBOTIQ_2F85):
        assert not choose_poses(checker, gripper, across_bar).collision_free[0]


def test_finger_buried_in_material_counts_as_collision():
    # A slab so large the opened franka finger sits wholly inside it.
    slab = trimesh.creation.box(bounds=[[-0.5, -0.5, -0.5], [-0.005, 0.5, 0.5]])
    contacts = np.array([[[-0.005, 0.0, 0.0], [0.005, 0.0, 0.0]]])
    poses, q = rolled(FRANKA, contacts, 1)
    assert CollisionChecker(slab).collides(FRANKA, poses, q)[0]
    assert sweep_hits(slab, FRANKA, poses[0], 0.01)


def test_wider_than_the_opening_is_refused():
    mesh = trimesh.creation.box((0.1, 0.02, 0.02))
    contacts = np.array([[[-0.05, 0.0, 0.0], [0.05, 0.0, 0.0]]])
    assert not choose_poses(CollisionChecker(mesh), FRANKA, contacts).collision_free[0]


@pytest.mark.parametrize("name", ["franka", "robotiq-2f85"])
def test_sweep_check_misses_no_collision_the_fine_fcl_sweep_finds(name):
    # Poses scattered around and through a bent tube: the voxel sweep may refuse a pose the fine fcl
    # sweep lets through (it is grown by a voxel), never the other way round, and rarely.
    mesh = trimesh.creation.annulus(r_min=0.02, r_max=0.03, height=0.12, sections=24)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(0.4, [1, 0, 0]))
    gripper = get_gripper(name)
    hand = hand_of(gripper)
    rng = np.random.default_rng(3)
    centres = rng.uniform(-0.06, 0.06, size=(60, 3))
    widths = rng.uniform(0.01, 0.07, size=60)
    axes = rng.normal(size=(60, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    contacts = np.stack([centres - axes * widths[:, None] / 2, centres + axes * widths[:, None] / 2], axis=1)
    poses = poses_from_contacts(contacts, hand.tcp_depth(widths), roll_angles(2)).reshape(-1, 4, 4)
    widths = np.repeat(widths, 2)
    checker = CollisionChecker(mesh)
    mine = checker.collides_at_width(gripper, poses, widths)
    reference = np.array([sweep_hits(mesh, gripper, p, w) for p, w in zip(poses, widths, strict=True)])
    assert 0.1 < reference.mean() < 0.95  # both answers occur
    assert not (reference & ~mine).any()
    assert (mine & ~reference).mean() < 0.1


def test_chosen_roll_is_the_middle_of_the_widest_free_arc():
    from gtp.poses import _free_arc

    mesh = trimesh.util.concatenate([trimesh.creation.box((0.03, 0.03, 0.12)), plate(-0.075)])
    rng = np.random.default_rng(5)
    x = rng.uniform(-0.02, 0.02, size=30)
    z = rng.uniform(-0.04, 0.04, size=30)
    contacts = np.stack([np.stack([-0.015 + 0 * x, x, z], 1), np.stack([0.015 + 0 * x, x, z], 1)], 1)
    gripper, rolls = get_gripper("robotiq-2f85"), 16
    checker = CollisionChecker(mesh)
    choice = choose_poses(checker, gripper, contacts, rolls=rolls)
    hand = hand_of(gripper)
    poses = poses_from_contacts(contacts, hand.tcp_depth(0.03), roll_angles(rolls))
    q = np.full(len(contacts) * rolls, hand.q_of_width(0.03))
    free = ~checker.collides(gripper, poses.reshape(-1, 4, 4), q).reshape(-1, rolls)
    free[:, 1::2] &= free[:, 0::2].any(axis=1, keepdims=True)
    best = np.argmax(np.where(free, _free_arc(free), -1), axis=1)
    has = free.any(axis=1)
    assert 0 < has.sum() < len(has) or has.all()
    np.testing.assert_array_equal(choice.collision_free, has)
    np.testing.assert_array_equal(choice.pose[has], poses[np.arange(len(contacts)), best][has])
