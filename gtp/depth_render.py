"""Single depth views of a mesh standing on a table, by ray casting from a pinhole camera, with noise.

For tests and benches: the world has z up and the table top at z = 0; cameras use the optical frame
(x right, y down, z forward); depth is the z of each hit in the camera frame, 0 where a ray meets
nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from gtp.pointfile import Intrinsics, depth_to_points
from gtp.rays import RayCaster

TABLE_PLANE = np.array([0.0, 0.0, 1.0, 0.0])  # z = 0, the object's side up
TABLE_HALF = 0.6  # the table is a 1.2 m square about the origin


@dataclass(frozen=True)
class DepthView:
    """depth (h, w) metres (0: no reading), the camera's intrinsics and (4, 4) camera-to-world pose."""

    depth: np.ndarray
    intrinsics: Intrinsics
    extrinsics: np.ndarray

    @property
    def viewpoint(self) -> np.ndarray:
        return self.extrinsics[:3, 3].copy()

    def points(self) -> np.ndarray:
        """(n, 3) world points of the pixels with a reading."""
        return depth_to_points(self.depth, self.intrinsics, self.extrinsics)


def on_table(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """A copy of the mesh in its most likely resting pose, its lowest point at z = 0 over the origin."""
    placed = mesh.copy()
    try:
        transforms, probabilities = placed.compute_stable_poses(n_samples=1)
        if len(transforms):
            placed.apply_transform(transforms[int(np.argmax(probabilities))])
    except Exception:  # noqa: BLE001 - an open mesh without a centre of mass keeps its own pose
        pass
    lo, hi = placed.bounds
    placed.apply_translation([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    return placed


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """(4, 4) camera-to-world pose of a camera at eye looking at target (optical frame)."""
    eye, target = np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, y, z, eye
    return pose


def orbit_camera(target: np.ndarray, distance: float, elevation_deg: float, azimuth_deg: float) -> np.ndarray:
    """Camera-to-world pose at a distance from target, raised by elevation, turned by azimuth about z."""
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    eye = np.asarray(target) + distance * np.array(
        [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]
    )
    return look_at(eye, target)


def render_depth(
    mesh: trimesh.Trimesh,
    extrinsics: np.ndarray,
    intrinsics: Intrinsics,
    size: tuple[int, int] = (480, 640),
    *,
    noise: float = 0.001,
    rng: np.random.Generator | None = None,
    table: bool = True,
    caster: RayCaster | None = None,
) -> DepthView:
    """The DepthView of the mesh (and the table z = 0 when table) from a camera; noise: depth sigma (m)."""
    h, w = size
    v, u = np.mgrid[0:h, 0:w]
    rays = np.stack(
        ((u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, np.ones((h, w))), -1
    )
    rays = rays.reshape(-1, 3)
    directions = rays @ extrinsics[:3, :3].T
    scale = np.linalg.norm(directions, axis=1)
    directions = directions / scale[:, None]
    origin = extrinsics[:3, 3]
    caster = caster or RayCaster(mesh)
    hit, where, _ = caster.first_hits(np.broadcast_to(origin, directions.shape), directions)
    distance = np.where(hit, np.linalg.norm(np.nan_to_num(where) - origin, axis=1), np.inf)
    if table:
        dz = directions[:, 2]
        t = np.where(dz < -1e-9, -origin[2] / np.where(dz < -1e-9, dz, -1.0), np.inf)
        at = origin + np.where(np.isfinite(t), t, 0.0)[:, None] * directions
        t = np.where((np.abs(at[:, 0]) <= TABLE_HALF) & (np.abs(at[:, 1]) <= TABLE_HALF), t, np.inf)
        distance = np.minimum(distance, t)
    depth = np.where(np.isfinite(distance), distance / scale, 0.0)  # z in the camera frame
    if noise > 0:
        rng = rng or np.random.default_rng(0)
        depth = np.where(depth > 0, depth + rng.normal(0.0, noise, depth.shape), 0.0)
    return DepthView(depth.reshape(h, w), intrinsics, np.asarray(extrinsics, dtype=np.float64))


# A camera of about a consumer depth sensor's field (640 x 480, about 56 degrees across).
DEFAULT_INTRINSICS = Intrinsics(fx=600.0, fy=600.0, cx=319.5, cy=239.5)


def standard_view(
    mesh: trimesh.Trimesh, index: int, *, noise: float = 0.001, seed: int = 0, caster: RayCaster | None = None
) -> DepthView:
    """View `index` of a placed mesh: cameras about 3 object sizes away (at least 0.45 m), raised 30 to
    60 degrees, turned 70 degrees apart about the object."""
    extent = float(np.max(mesh.extents))
    distance = max(0.45, 2.2 * extent)
    target = np.array([0.0, 0.0, mesh.bounds[1][2] / 2])
    elevation = (35.0, 55.0, 45.0, 30.0, 60.0)[index % 5]
    azimuth = 20.0 + 70.0 * index
    pose = orbit_camera(target, distance, elevation, azimuth)
    rng = np.random.default_rng([seed, index])
    return render_depth(mesh, pose, DEFAULT_INTRINSICS, noise=noise, rng=rng, caster=caster)
