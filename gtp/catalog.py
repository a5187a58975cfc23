"""The demo catalog: the seven objects of the study's Table 1, built from primitives with known parts.

Sizes are plausible real-world ones, in metres. Every mesh is watertight (unions by manifold3d), and
every face carries the label of the primitive it came from, so segmentation can be scored against it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from gtp import tol

_SECTIONS = 64
# Unions are subdivided to edges no longer than this, so face counts track surface area.
_MAX_EDGE = 0.006


@dataclass(frozen=True)
class CatalogObject:
    """A generated object: name, category, watertight mesh, (f,) int ground-truth part per face."""

    name: str
    category: str
    mesh: trimesh.Trimesh
    face_labels: np.ndarray
    part_names: tuple[str, ...]


def _densify(line: np.ndarray, labels: list[int], step: float = 0.003) -> tuple[np.ndarray, list[int]]:
    """The profile with long segments cut into pieces of about `step`, labels carried along."""
    points, out = [line[0]], []
    for (a, b), label in zip(zip(line[:-1], line[1:], strict=True), labels, strict=True):
        pieces = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        for t in np.linspace(0, 1, pieces + 1)[1:]:
            points.append(a + t * (b - a))
            out.append(label)
    return np.asarray(points), out


def _revolve(profile: list[tuple[float, float]], labels: list[int]) -> tuple[trimesh.Trimesh, np.ndarray]:
    """Solid of revolution about z of a closed (r, z) profile from the axis round to the axis.

    labels[i] is the part of the band swept by profile segment i.
    """
    line, labels = _densify(np.asarray(profile, dtype=np.float64), labels)
    mesh = trimesh.creation.revolve(line, sections=_SECTIONS)
    mesh.merge_vertices()
    trimesh.repair.fix_normals(mesh)
    # Label each face by the profile segment nearest to its centroid in the (r, z) half-plane.
    centres = np.asarray(mesh.triangles_center)
    rz = np.column_stack((np.hypot(centres[:, 0], centres[:, 1]), centres[:, 2]))
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(
        np.einsum("fsd,sd->fs", rz[:, None, :] - a[None], ab) / np.maximum((ab**2).sum(1), tol.TINY_AREA),
        0,
        1,
    )
    nearest = a[None] + t[..., None] * ab[None]
    segment = np.argmin(np.linalg.norm(rz[:, None, :] - nearest, axis=2), axis=1)
    return mesh, np.asarray(labels)[segment]


def _union(pieces: list[trimesh.Trimesh]) -> tuple[trimesh.Trimesh, np.ndarray]:
    """Watertight union of pieces and (f,) int the piece each face came from (nearest piece surface)."""
    mesh = trimesh.boolean.union(pieces, engine="manifold")
    vertices, faces = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=_MAX_EDGE)
    mesh = trimesh.Trimesh(vertices, faces, process=True)
    trimesh.repair.fix_normals(mesh)
    centres = np.asarray(mesh.triangles_center)
    rng = np.random.default_rng(0)
    distances = np.column_stack(
        [cKDTree(trimesh.sample.sample_surface(p, 40000, seed=rng)[0]).query(centres)[0] for p in pieces]
    )
    return mesh, np.argmin(distances, axis=1)


def lightbulb() -> CatalogObject:
    r_bulb, r_base = 0.030, 0.013
    profile = [(0.0, 0.0), (r_base * 0.7, 0.0), (r_base, 0.004), (r_base, 0.030)]
    labels = [1, 1, 1]
    # The glass: a sphere of radius r_bulb centred above the base, joined to the base's rim.
    centre = 0.030 + np.sqrt(r_bulb**2 - r_base**2)
    start = np.arcsin(-np.sqrt(r_bulb**2 - r_base**2) / r_bulb)
    for angle in np.linspace(start, np.pi / 2, 24)[1:]:
        profile.append((r_bulb * np.cos(angle), centre + r_bulb * np.sin(angle)))
        labels.append(0)
    profile[-1] = (0.0, profile[-1][1])
    mesh, face_labels = _revolve(profile, labels)
    return CatalogObject("lightbulb", "light_bulb", mesh, face_labels, ("bulb", "base"))


def screwdriver() -> CatalogObject:
    profile = [
        (0.0, 0.0),
        (0.012, 0.0),
        (0.014, 0.004),
        (0.014, 0.096),
        (0.011, 0.100),
        (0.006, 0.100),
        (0.006, 0.120),
        (0.003, 0.120),
        (0.003, 0.215),
        (0.0, 0.215),
    ]
    labels = [0, 0, 0, 0, 0, 1, 1, 2, 2]
    mesh, face_labels = _revolve(profile, labels)
    return CatalogObject("screwdriver", "screwdriver", mesh, face_labels, ("handle", "ferrule", "shank"))


def bottle() -> CatalogObject:
    profile = [(0.0, 0.0), (0.033, 0.0), (0.035, 0.003), (0.035, 0.150)]
    labels = [0, 0, 0]
    # A conical shoulder from the body's radius to the neck's.
    profile.append((0.013, 0.190))
    labels.append(1)
    profile += [(0.013, 0.232), (0.0, 0.232)]
    labels += [2, 2]
    mesh, face_labels = _revolve(profile, labels)
    return CatalogObject("bottle", "bottle", mesh, face_labels, ("body", "shoulder", "neck"))


def mug() -> CatalogObject:
    outer, wall, height, floor = 0.040, 0.005, 0.095, 0.006
    body = trimesh.creation.revolve(
        np.array(
            [
                [0.0, 0.0],
                [outer, 0.0],
                [outer, height],
                [outer - wall, height],
                [outer - wall, floor],
                [0.0, floor],
            ]
        ),
        sections=_SECTIONS,
    )
    handle = trimesh.creation.torus(
        major_radius=0.027, minor_radius=0.0065, major_sections=48, minor_sections=16
    )
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    handle.apply_translation([outer + 0.006, 0.0, height / 2])
    # Keep only the half of the torus outside the body, so the handle does not poke into the cup.
    handle = trimesh.boolean.difference(
        [
            handle,
            trimesh.creation.cylinder(
                radius=outer - wall / 2, height=height, sections=_SECTIONS
            ).apply_translation([0, 0, height / 2]),
        ],
        engine="manifold",
    )
    mesh, face_labels = _union([body, handle])
    return CatalogObject("mug", "mug", mesh, face_labels, ("body", "handle"))


def ring_torus() -> CatalogObject:
    mesh = trimesh.creation.torus(
        major_radius=0.034, minor_radius=0.008, major_sections=64, minor_sections=24
    )
    trimesh.repair.fix_normals(mesh)
    return CatalogObject("ring torus", "ring", mesh, np.zeros(len(mesh.faces), dtype=np.int64), ("ring",))


def ring_band() -> CatalogObject:
    mesh = trimesh.creation.annulus(r_min=0.030, r_max=0.037, height=0.014, sections=_SECTIONS)
    trimesh.repair.fix_normals(mesh)
    return CatalogObject("ring band", "ring", mesh, np.zeros(len(mesh.faces), dtype=np.int64), ("band",))


def door_handle_extender() -> CatalogObject:
    collar = trimesh.creation.cylinder(radius=0.022, height=0.045, sections=_SECTIONS)
    collar.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    lever = trimesh.creation.box([0.130, 0.024, 0.016])
    lever.apply_translation([0.080, 0.0, 0.0])
    mesh, face_labels = _union([collar, lever])
    return CatalogObject("door handle extender", "door_handle", mesh, face_labels, ("collar", "lever"))


BUILDERS: tuple[Callable[[], CatalogObject], ...] = (
    bottle,
    door_handle_extender,
    lightbulb,
    mug,
    ring_torus,
    ring_band,
    screwdriver,
)


def demo_catalog() -> list[CatalogObject]:
    """The seven objects of the study's Table 1, in the table's order."""
    return [build() for build in BUILDERS]
