"""Superquadric value type: inside-outside function, sampling, volume, pose and canonical form."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.special import beta as beta_fn

from gtp import tol

# Euler angles are scipy's extrinsic "xyz": part2world = Rz(r3) @ Ry(r2) @ Rx(r1).
EULER_CONVENTION = "xyz"


def _signed_pow(base: np.ndarray, exponent: float) -> np.ndarray:
    return np.sign(base) * np.abs(base) ** exponent


@dataclass(frozen=True, eq=False)
class Superquadric:
    """A superquadric solid: shape (e1, e2), scales (a1, a2, a3) and its pose.

    shape       : (2,) float, e1 (north-south exponent, z) and e2 (east-west, x-y)
    scale       : (3,) float, half-extents along the part's own x, y, z
    rotation    : (3, 3) float, world_from_part rotation (columns are the part axes in the world)
    translation : (3,) float, the part's centre in the world
    """

    shape: np.ndarray
    scale: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray

    def __post_init__(self) -> None:
        for name, shape in (("shape", (2,)), ("scale", (3,)), ("rotation", (3, 3)), ("translation", (3,))):
            value = np.array(getattr(self, name), dtype=np.float64)
            if value.shape != shape:
                raise ValueError(f"Superquadric.{name} must have shape {shape}, got {value.shape}")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"Superquadric.{name} must be finite")
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if np.any(self.shape <= 0):
            raise ValueError(f"Superquadric.shape exponents must be positive, got {self.shape.tolist()}")
        if np.any(self.scale <= 0):
            raise ValueError(f"Superquadric.scale must be positive in every axis, got {self.scale.tolist()}")

    # ---- constructors and exports -------------------------------------------------------------
    @classmethod
    def from_euler(cls, shape: Any, scale: Any, euler: Any, translation: Any) -> Superquadric:
        """Superquadric from Euler angles in the module's convention."""
        rotation = Rotation.from_euler(EULER_CONVENTION, np.asarray(euler, dtype=np.float64)).as_matrix()
        return cls(shape, scale, rotation, translation)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Superquadric:
        """Superquadric from its JSON form (rotation wins over euler when both are present)."""
        if "rotation" in data:
            return cls(data["shape"], data["scale"], data["rotation"], data["translation"])
        return cls.from_euler(data["shape"], data["scale"], data["euler"], data["translation"])

    def to_dict(self) -> dict[str, Any]:
        """The API's JSON form: shape, scale, euler, rotation, translation."""
        return {
            "shape": self.shape.tolist(),
            "scale": self.scale.tolist(),
            "euler": self.euler.tolist(),
            "rotation": self.rotation.tolist(),
            "translation": self.translation.tolist(),
        }

    @property
    def euler(self) -> np.ndarray:
        """(3,) float Euler angles in [0, 2*pi), convention EULER_CONVENTION."""
        angles = Rotation.from_matrix(self.rotation).as_euler(EULER_CONVENTION)
        return np.mod(angles, 2 * np.pi)

    @property
    def world_from_part(self) -> np.ndarray:
        """(4, 4) float homogeneous transform, part frame to world frame."""
        matrix = np.eye(4)
        matrix[:3, :3] = self.rotation
        matrix[:3, 3] = self.translation
        return matrix

    @property
    def volume(self) -> float:
        """Closed-form volume: 2 a1 a2 a3 e1 e2 B(e1/2 + 1, e1) B(e2/2, e2/2)."""
        e1, e2 = self.shape
        a1, a2, a3 = self.scale
        return float(2.0 * a1 * a2 * a3 * e1 * e2 * beta_fn(e1 / 2 + 1, e1) * beta_fn(e2 / 2, e2 / 2))

    # ---- geometry -----------------------------------------------------------------------------
    def to_part(self, points: Any) -> np.ndarray:
        """(n, 3) points expressed in the part's own frame."""
        points = np.asanyarray(points, dtype=np.float64)
        return (points - self.translation) @ self.rotation

    def inside_outside(self, points: Any) -> np.ndarray:
        """(n,) float F: < 1 inside, = 1 on the surface, > 1 outside; points in the world frame."""
        return inside_outside_local(self.to_part(points), self.shape, self.scale)

    def contains(self, points: Any) -> np.ndarray:
        """(n,) bool, True where a world point lies inside the solid."""
        return self.inside_outside(points) < 1.0

    def surface_points_local(self, eta: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """(n, 3) surface points in the part frame at latitude eta and longitude omega."""
        e1, e2 = self.shape
        a1, a2, a3 = self.scale
        ce, se = _signed_pow(np.cos(eta), e1), _signed_pow(np.sin(eta), e1)
        co, so = _signed_pow(np.cos(omega), e2), _signed_pow(np.sin(omega), e2)
        return np.column_stack((a1 * ce * co, a2 * ce * so, a3 * se))

    def sample_surface(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, 3) near-uniform surface points in the world frame.

        Draws a dense parametric set, weights each point by the local area element estimated from a
        triangulation, and resamples n of them by area: uniform to the resolution of the grid.
        """
        params, faces = self._parameter_grid(48)
        corners = self.surface_points_local(params[:, 0], params[:, 1])[faces]  # (f, 3, 3)
        areas = 0.5 * np.linalg.norm(
            np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1
        )
        chosen = rng.choice(len(faces), size=n, p=areas / areas.sum())
        bary = rng.random((n, 2))
        flip = bary.sum(axis=1) > 1
        bary[flip] = 1 - bary[flip]
        # Interpolate the surface parameters, not the positions, so every point is exactly on the surface.
        t = params[faces[chosen]]  # (n, 3, 2)
        eta_omega = t[:, 0] + bary[:, :1] * (t[:, 1] - t[:, 0]) + bary[:, 1:] * (t[:, 2] - t[:, 0])
        local = self.surface_points_local(eta_omega[:, 0], eta_omega[:, 1])
        return local @ self.rotation.T + self.translation

    @staticmethod
    def _parameter_grid(resolution: int) -> tuple[np.ndarray, np.ndarray]:
        """(v, 2) float (eta, omega) grid and (f, 3) int triangles over it."""
        eta = np.linspace(-np.pi / 2, np.pi / 2, resolution + 1)
        omega = np.linspace(-np.pi, np.pi, 2 * resolution + 1)
        ee, oo = np.meshgrid(eta, omega, indexing="ij")
        rows, cols = ee.shape
        idx = np.arange(rows * cols).reshape(rows, cols)
        a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
        c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
        faces = np.concatenate([np.column_stack((a, b, c)), np.column_stack((a, c, d))])
        return np.column_stack((ee.ravel(), oo.ravel())), faces

    def to_mesh(self, resolution: int = 32):  # -> trimesh.Trimesh
        """A closed triangle mesh of the surface in the world frame, for viewing."""
        import trimesh

        params, faces = self._parameter_grid(resolution)
        vertices = self.surface_points_local(params[:, 0], params[:, 1]) @ self.rotation.T + self.translation
        mesh = trimesh.Trimesh(vertices, faces, process=True)  # merges the poles and the seam
        mesh.update_faces(mesh.nondegenerate_faces())
        mesh.remove_unreferenced_vertices()
        trimesh.repair.fix_normals(mesh)
        return mesh

    # ---- canonical form -------------------------------------------------------------------------
    def canonical(self) -> Superquadric:
        """The same solid with a unique description.

        The solid is symmetric under flipping any axis and under swapping x and y; when e1 equals e2
        it is also symmetric under any permutation of its three axes. The canonical description sorts
        the interchangeable axes by decreasing scale and fixes each axis' sign so that its largest
        world component is positive (z is then x cross y).
        """
        e1, e2 = self.shape
        scale = self.scale.copy()
        rotation = self.rotation.copy()
        if abs(e1 - e2) <= tol.SHAPE_TIE:
            order = np.argsort(-scale, kind="stable")
        else:
            order = np.array([0, 1, 2]) if scale[0] >= scale[1] else np.array([1, 0, 2])
        scale = scale[order]
        rotation = rotation[:, order]
        for axis in range(2):
            column = rotation[:, axis]
            if column[np.argmax(np.abs(column) + np.arange(3) * tol.SIGN_TIE_BREAK)] < 0:
                rotation[:, axis] = -column
        rotation[:, 2] = np.cross(rotation[:, 0], rotation[:, 1])
        return Superquadric(self.shape, scale, rotation, self.translation)

    def isclose(self, other: Superquadric, atol: float = tol.SAME_SOLID) -> bool:
        """True when both describe the same solid, up to axis relabelling and flips."""
        a, b = self.canonical(), other.canonical()
        return bool(
            np.allclose(a.shape, b.shape, atol=atol)
            and np.allclose(a.scale, b.scale, atol=atol)
            and np.allclose(a.translation, b.translation, atol=atol)
            and np.allclose(a.rotation, b.rotation, atol=max(atol, tol.SAME_SOLID) * 10)
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Superquadric):
            return NotImplemented
        return self.isclose(other)

    __hash__ = None  # type: ignore[assignment]


def inside_outside_local(local: np.ndarray, shape: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """(n,) float inside-outside F of points already in the part frame."""
    e1, e2 = shape
    ax = np.abs(local / scale)
    xy = ax[:, 0] ** (2.0 / e2) + ax[:, 1] ** (2.0 / e2)
    return xy ** (e2 / e1) + ax[:, 2] ** (2.0 / e1)
