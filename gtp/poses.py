"""Gripper poses for contact pairs: rolls about the closing axis, fcl collision checks, jaws closed by rays.

A pose is a (4, 4) mesh_from_gripper transform: the gripper frame (API.md) in the mesh frame. For a
contact pair the closing axis x runs from c1 to c2 and the grasp centre is their midpoint, so the only
freedom left is the roll of the hand about x: the approach z turns in the plane normal to x.
Tilting the approach any other way would move x off the contacts, so rolls are all we search.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from gtp import tol
from gtp.grasps import perpendicular_basis
from gtp.gripper import Gripper
from gtp.hand import approach_q, hand_of
from gtp.rays import RayCaster
from gtp.sweep import ObjectSweep

# A planned pair must be this much narrower than the opening on each side, so the pads start clear of it
# (more than the sweep grid's growth of a voxel and its rounding).
CLOSING_MARGIN = 0.0025


def roll_angles(r: int) -> np.ndarray:
    """(r,) float roll angles evenly spaced over a full turn, starting at 0."""
    return np.arange(r) * (2 * np.pi / r)


def poses_from_contacts(
    contacts: np.ndarray, centre_depth: float | np.ndarray, rolls: np.ndarray
) -> np.ndarray:
    """(k, r, 4, 4) float mesh_from_gripper poses of k contact pairs at r roll angles.

    centre_depth : the TCP's z in the gripper frame, one for all pairs or (k,) one per pair
    contacts : (k, 2, 3) float, jaw 1 then jaw 2; x runs c1 -> c2 and the grasp centre is the midpoint
    rolls    : (r,) float radians; roll 0 puts the approach along the first perpendicular_basis vector
    """
    contacts = np.asanyarray(contacts, dtype=np.float64)
    rolls = np.asanyarray(rolls, dtype=np.float64)
    axis = contacts[:, 1] - contacts[:, 0]
    x = axis / np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), tol.NONZERO)  # (k, 3)
    e1, e2 = perpendicular_basis(x)
    z = np.cos(rolls)[None, :, None] * e1[:, None] + np.sin(rolls)[None, :, None] * e2[:, None]  # (k, r, 3)
    x = np.broadcast_to(x[:, None], z.shape)
    y = np.cross(z, x)  # y = z x x keeps the frame right-handed
    centre = contacts.mean(axis=1)[:, None]  # (k, 1, 3)
    poses = np.zeros((*z.shape[:2], 4, 4))
    poses[..., :3, 0], poses[..., :3, 1], poses[..., :3, 2] = x, y, z
    depth = np.asarray(centre_depth, dtype=np.float64)
    depth = depth.reshape(-1, 1, 1) if depth.ndim else depth
    poses[..., :3, 3] = centre - depth * z
    poses[..., 3, 3] = 1.0
    return poses


def grasp_centres(gripper: Gripper, poses: np.ndarray, widths: np.ndarray | None = None) -> np.ndarray:
    """(m, 3) float TCPs of (m, 4, 4) poses: the flange origin pushed along z by the hand's TCP depth at
    each grasp's width (default: at the hand's opening)."""
    hand = hand_of(gripper)
    w = np.full(len(poses), min(gripper.max_opening, hand.max_opening)) if widths is None else widths
    depth = hand.tcp_depth(np.asarray(w, dtype=np.float64))
    return poses[:, :3, 3] + np.asarray(depth).reshape(-1, 1) * poses[:, :3, 2]


def to_gripper_frame(poses: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(k, q, 3) float points of (k, q, 3) mesh-frame points in the frames of (k, 4, 4) poses."""
    rotation, origin = poses[:, :3, :3], poses[:, :3, 3]
    return np.einsum("kji,kqj->kqi", rotation, points - origin[:, None])


class CollisionChecker:
    """Collision of a hand's closing sweep with one mesh (and an optional support plane); build once per
    mesh and reuse. See gtp.sweep: the object's surface is sampled once, each hand's sweep is voxelised
    once per process."""

    def __init__(
        self, mesh: trimesh.Trimesh, plane: np.ndarray | None = None, *, points: ObjectSweep | None = None
    ):
        self.mesh = mesh
        self.plane = None if plane is None else np.asarray(plane, dtype=np.float64)
        self.sweep = points if points is not None else ObjectSweep(mesh)
        if self.plane is not None:
            self.sweep = self.sweep.with_plane(self.plane)

    def with_plane(self, plane: np.ndarray | None) -> CollisionChecker:
        """The same object's checker with a support plane (or without one), sharing the surface samples."""
        return CollisionChecker(self.mesh, plane, points=self.sweep.with_plane(None))

    def collides(
        self, gripper: Gripper, poses: np.ndarray, q_stop: np.ndarray, *, q_from: float | None = None
    ) -> np.ndarray:
        """(m,) bool: the hand's sweep at (m, 4, 4) mesh_from_gripper poses meets the object or the plane.

        q_stop : (m, 2) or (m,) joint values where the left and right pads stop; q_from : the approach
        joint value (default: the gripper's opening)
        """
        hand = hand_of(gripper)
        poses = np.asanyarray(poses, dtype=np.float64).reshape(-1, 4, 4)
        start = approach_q(gripper, hand) if q_from is None else q_from
        stop = np.asarray(q_stop, dtype=np.float64)
        stop = np.broadcast_to(stop.reshape(len(poses), -1), (len(poses), 2))
        return self.sweep.collides(hand, poses, np.full(len(poses), start), stop)

    def collides_at_width(self, gripper: Gripper, poses: np.ndarray, widths: np.ndarray) -> np.ndarray:
        """(m,) bool: as collides, with both pads stopping where the pads are `widths` apart."""
        hand = hand_of(gripper)
        q = hand.q_of_width(np.asarray(widths, dtype=np.float64))
        return self.collides(gripper, poses, np.stack((q, q), axis=-1).reshape(-1, 2))


@dataclass(frozen=True)
class PoseChoice:
    """The chosen pose of each of k contact pairs.

    pose           : (k, 4, 4) float mesh_from_gripper (the free roll farthest from a colliding one)
    collision_free : (k,) bool, some roll is free and the contacts fit the pads
    clearance      : (k,) float, 0 where free and -1 where it collides (kept for the stored records)
    free_rolls     : (k,) int, how many of the rolls tried were collision-free
    """

    pose: np.ndarray
    collision_free: np.ndarray
    clearance: np.ndarray
    free_rolls: np.ndarray

    @property
    def approach(self) -> np.ndarray:
        """(k, 3) float approach directions: the poses' z axes."""
        return self.pose[:, :3, 2]


def choose_poses(
    checker: CollisionChecker, gripper: Gripper, contacts: np.ndarray, *, rolls: int = tol.ROLLS
) -> PoseChoice:
    """PoseChoice for (k, 2, 3) contact pairs: of r rolls about the closing axis, the free one farthest (in
    roll steps) from a colliding roll, so the hand sits in the middle of its free arc.

    Each pose puts the TCP at the pair's midpoint for the pads at the pair's width (the flange depth
    depends on the width); the sweep is checked from the approach opening down to that width.
    """
    contacts = np.asanyarray(contacts, dtype=np.float64).reshape(-1, 2, 3)
    hand = hand_of(gripper)
    k = len(contacts)
    width = np.linalg.norm(contacts[:, 1] - contacts[:, 0], axis=1)
    opening = min(gripper.max_opening, hand.max_opening)
    depth = hand.tcp_depth(width)
    poses = poses_from_contacts(contacts, depth, roll_angles(rolls))  # (k, r, 4, 4)
    fits = (width > max(hand.min_opening, 0.0)) & (width <= opening - 2 * CLOSING_MARGIN)
    free = np.zeros((k, rolls), dtype=bool)
    # every other roll first; the rest only for pairs with a free roll among those (an arc narrower
    # than two roll steps is given up: such a pose is a pose error away from a collision)
    coarse = np.arange(0, rolls, 2) if rolls >= 8 else np.arange(rolls)
    fine = np.setdiff1d(np.arange(rolls), coarse)
    for subset in (coarse, fine):
        rows = np.flatnonzero(fits if subset is coarse else fits & free.any(axis=1))
        if len(rows) == 0 or len(subset) == 0:
            continue
        q = np.repeat(hand.q_of_width(width[rows]), len(subset))
        hit = checker.collides(gripper, poses[rows][:, subset].reshape(-1, 4, 4), q)
        free[np.ix_(rows, subset)] = ~hit.reshape(len(rows), len(subset))
    arc = _free_arc(free)
    best = np.argmax(np.where(free, arc, -1), axis=1)  # first roll wins an exact tie: deterministic
    pick = np.arange(k)
    any_free = np.asarray(free.any(axis=1))
    return PoseChoice(poses[pick, best], any_free, np.where(any_free, 0.0, -1.0), free.sum(axis=1))


def _free_arc(free: np.ndarray) -> np.ndarray:
    """(k, r) int for (k, r) bool free rolls: roll steps to the nearest colliding roll (r if none)."""
    k, r = free.shape
    arc = np.where(free, r, 0)
    for d in range(r // 2, 0, -1):
        blocked = ~np.roll(free, d, axis=1) | ~np.roll(free, -d, axis=1)
        arc = np.where(free & blocked, d, arc)
    return arc


def close_on_axes(
    caster: RayCaster, centres: np.ndarray, axes: np.ndarray, half_opening: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Jaws closed along m lines: (m,) bool closed, (m, 3) c1, (m,) int f1, (m, 3) c2, (m,) int f2.

    Jaw 1 starts at centre - half_opening * axis and moves along +axis, jaw 2 from the other end along
    -axis; each stops at the first surface it meets. closed: both met a surface within the opening.
    centres : (m, 3) float grasp centres; axes : (m, 3) float unit closing directions
    """
    centres = np.asanyarray(centres, dtype=np.float64)
    axes = np.asanyarray(axes, dtype=np.float64)
    m = len(centres)
    origins = np.concatenate((centres - half_opening * axes, centres + half_opening * axes))
    directions = np.concatenate((axes, -axes))
    hit, where, face = caster.first_hits(origins, directions)  # one batch: (2m,)
    reach = np.where(hit, np.einsum("md,md->m", np.nan_to_num(where) - origins, directions), np.inf)
    t1, t2 = reach[:m], reach[m:]
    closed = hit[:m] & hit[m:] & (t1 + t2 <= 2 * half_opening)
    c1 = np.where(closed[:, None], where[:m], np.nan)
    c2 = np.where(closed[:, None], where[m:], np.nan)
    return closed, c1, np.where(closed, face[:m], -1), c2, np.where(closed, face[m:], -1)
