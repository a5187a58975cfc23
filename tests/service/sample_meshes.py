"""Small meshes and file payloads for the service tests."""

from __future__ import annotations

import numpy as np
import trimesh


def store_meshes(url: str, *meshes: tuple[str, trimesh.Trimesh]) -> list[int]:
    """The ids of the objects stored through the service from the (name, mesh) pairs, as STL uploads
    (4 grasps per part), in a database already migrated."""
    from service.app.usecases import Service, store_upload
    from service.settings import Settings

    service = Service.from_settings(Settings(database_url=url, grasps_per_part=4))
    try:
        return [
            store_upload(service, export(mesh, "stl"), "stl", name=name, category=None,
                         grasps_per_part=4, mu=0.5)[0].row.id
            for name, mesh in meshes
        ]  # fmt: skip
    finally:
        service.close()


def export(mesh: trimesh.Trimesh | trimesh.Scene, file_type: str) -> bytes:
    data = mesh.export(file_type=file_type)
    return data.encode() if isinstance(data, str) else data


def capsule(height: float = 0.10, radius: float = 0.02) -> trimesh.Trimesh:
    """A few hundred faces: a handle-like part."""
    return trimesh.creation.capsule(height=height, radius=radius, count=[16, 16])


def dumbbell() -> trimesh.Trimesh:
    """Two boxes on a bar: an object with distinct parts, about 40 faces after union."""
    bar = trimesh.creation.cylinder(radius=0.012, height=0.12, sections=24)
    ends = [
        trimesh.creation.box((0.05, 0.05, 0.03), trimesh.transformations.translation_matrix([0, 0, z]))
        for z in (-0.07, 0.07)
    ]
    return trimesh.util.concatenate([bar, *ends])


def box(extents: tuple[float, float, float] = (0.04, 0.06, 0.10)) -> trimesh.Trimesh:
    return trimesh.creation.box(extents)


def truncated_stl() -> bytes:
    data = export(capsule(), "stl")
    return data[: len(data) // 2]


def nan_ply() -> bytes:
    mesh = box()
    vertices = np.array(mesh.vertices)
    vertices[3] = np.nan
    return export(trimesh.Trimesh(vertices, mesh.faces, process=False), "ply")


def flat_stl() -> bytes:
    """A square sheet: triangles with area, no volume."""
    vertices = [[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0.1, 0.1, 0]]
    return export(trimesh.Trimesh(vertices, [[0, 1, 2], [1, 3, 2]], process=False), "stl")


def coloured_ply() -> bytes:
    mesh = capsule()
    mesh.visual.vertex_colors = np.tile([200, 30, 30, 255], (len(mesh.vertices), 1))
    return export(mesh, "ply")


def textured_obj() -> bytes:
    """An OBJ with texture coordinates, normals and a material library it does not ship."""
    mesh = box()
    lines = ["mtllib box.mtl", "usemtl wood"]
    lines += [f"v {x} {y} {z}" for x, y, z in mesh.vertices]
    lines += [f"vt {u} {v}" for u, v in np.random.default_rng(0).random((len(mesh.vertices), 2))]
    lines += [f"vn {x} {y} {z}" for x, y, z in mesh.vertex_normals]
    lines += ["f " + " ".join(f"{i + 1}/{i + 1}/{i + 1}" for i in face) for face in mesh.faces]
    return ("\n".join(lines) + "\n").encode()


def two_body_scene() -> tuple[bytes, trimesh.Trimesh, trimesh.Trimesh]:
    """A GLB with a capsule and a box, each placed by its node transform."""
    scene = trimesh.Scene()
    a, b = capsule(), box()
    scene.add_geometry(
        a, node_name="handle", transform=trimesh.transformations.translation_matrix([0.2, 0, 0])
    )
    scene.add_geometry(b, node_name="head", transform=trimesh.transformations.translation_matrix([0, 0.3, 0]))
    return export(scene, "glb"), a, b


def open_box() -> bytes:
    """A box with one side missing: not watertight."""
    mesh = box()
    return export(trimesh.Trimesh(mesh.vertices, mesh.faces[2:], process=False), "ply")
