"""Independent checks of gripper poses: a different code path from gtp.poses.CollisionChecker.

Collision: trimesh's CollisionManager on freshly built box meshes (mesh-vs-mesh BVHs, not gtp's
box-vs-BVH objects), plus a lattice of points inside each box tested with trimesh's `contains`, which
catches a box buried wholly inside the material. And fcl alone, every box against one BVH of the whole
mesh, unscreened: what the checker's answers must equal.
"""

from __future__ import annotations

import fcl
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


def fcl_whole_mesh(mesh: trimesh.Trimesh) -> fcl.CollisionObject:
    """One fcl BVH of all the mesh's triangles."""
    bvh = fcl.BVHModel()
    bvh.beginModel(len(mesh.vertices), len(mesh.faces))
    bvh.addSubModel(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64))
    bvh.endModel()
    return fcl.CollisionObject(bvh, fcl.Transform())


def fcl_box_hits(target: fcl.CollisionObject, extents: np.ndarray, transform: np.ndarray) -> bool:
    """fcl's answer for a box of the given extents placed by a 4x4 transform against the target."""
    box = fcl.CollisionObject(fcl.Box(*extents), fcl.Transform(transform[:3, :3], transform[:3, 3]))
    return fcl.collide(box, target, fcl.CollisionRequest(), fcl.CollisionResult()) > 0


def fcl_gripper_hits(mesh: trimesh.Trimesh, gripper: Gripper, poses: np.ndarray, margin: float) -> np.ndarray:
    """(m,) bool: some box of the opened gripper, grown by margin on every side, meets a triangle;
    every box asked of fcl."""
    target = fcl_whole_mesh(mesh)
    extents, gripper_from_box = gripper.collision_geometry()
    return np.array(
        [
            any(
                fcl_box_hits(target, e + 2 * margin, pose @ local)
                for e, local in zip(extents, gripper_from_box, strict=True)
            )
            for pose in poses
        ],
        dtype=bool,
    )
