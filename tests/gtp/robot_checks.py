"""Independent checks of gripper poses: a different code path from gtp.poses.CollisionChecker.

Collision: trimesh's CollisionManager on freshly built box meshes (mesh-vs-mesh BVHs, not gtp's
box-vs-BVH objects), plus a lattice of points inside each box tested with trimesh's `contains`, which
catches a box buried wholly inside the material.
"""

from __future__ import annotations

import numpy as np
import trimesh

from gtp.gripper import Gripper


def box_lattice(extents: np.ndarray, transform: np.ndarray, steps: int = 4) -> np.ndarray:
    """(steps^3, 3) points on a lattice filling a box of the given extents placed by a 4x4 transform."""
    ticks = [np.linspace(-e / 2, e / 2, steps) for e in extents]
    local = np.stack(np.meshgrid(*ticks, indexing="ij"), axis=-1).reshape(-1, 3)
    return trimesh.transform_points(local, transform)


def opened_gripper_hits(mesh: trimesh.Trimesh, gripper: Gripper, pose: np.ndarray) -> bool:
    """True when the gripper opened to max_opening at the 4x4 pose intersects the mesh."""
    manager = trimesh.collision.CollisionManager()
    manager.add_object("object", mesh)
    extents, transforms = gripper.collision_geometry()
    for e, t in zip(extents, transforms, strict=True):
        box = trimesh.creation.box(e)
        if manager.in_collision_single(box, transform=pose @ t):
            return True
        if mesh.contains(box_lattice(e * 0.98, pose @ t)).any():
            return True
    return False


def contacts_between_pads(
    gripper: Gripper, pose: np.ndarray, contacts: np.ndarray, atol: float = 1e-7
) -> bool:
    """True when both (2, 3) contacts lie on the pose's x axis through the grasp centre, between the pads."""
    local = trimesh.transform_points(contacts, np.linalg.inv(pose))
    on_axis = np.allclose(local[:, 1], 0.0, atol=atol) and np.allclose(
        local[:, 2], gripper.centre_depth, atol=atol
    )
    inside = bool(np.all(np.abs(local[:, 0]) <= gripper.max_opening / 2 + atol))
    z_lo, z_hi = gripper.finger_z
    pads = z_lo <= gripper.centre_depth <= z_hi and gripper.finger_width > 0
    return on_axis and inside and pads
