"""gtp.meshfile: the per-face map back to the upload, scene instancing counted before flattening, ASCII
STL, and the unit warnings."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hostile_inputs import box, export, instancing_bomb, with_flipped_faces

from gtp.meshfile import MeshError, load_mesh


def _messy() -> tuple[np.ndarray, np.ndarray]:
    """A closed box whose face list also holds degenerate and duplicate faces, interleaved."""
    b = box()
    vertices = np.vstack([b.vertices, [[0.5, 0.5, 0.5]]])  # one stray vertex for the sliver
    faces = []
    for i, face in enumerate(b.faces):
        faces.append(face)
        if i % 3 == 0:
            faces.append(face[::-1])  # the same triangle again, reversed: a duplicate
        if i % 4 == 1:
            faces.append([face[0], face[0], face[1]])  # two equal corners: degenerate
    faces.append([0, 1, 1])
    return vertices, np.array(faces)


def _corners(triangles: np.ndarray) -> list[list[tuple[float, ...]]]:
    """(f, 3, 3) triangles as sorted corner lists, rounded past float32 export noise."""
    return [sorted(map(tuple, t)) for t in np.asarray(triangles).round(6).tolist()]


@pytest.mark.parametrize("fmt", ["ply", "obj", "off", "stl"])
def test_input_faces_name_the_uploaded_face_of_every_cleaned_face(fmt: str) -> None:
    vertices, faces = _messy()
    data = export(trimesh.Trimesh(vertices, faces, process=False), fmt)
    loaded = load_mesh(data, fmt, max_faces=1000)
    assert loaded.n_input_faces == len(faces)
    assert len(loaded.input_faces) == len(loaded.mesh.faces) == 12
    assert np.all(np.diff(loaded.input_faces) > 0), "cleaning keeps the upload's face order"
    # Each cleaned face has the corners of the uploaded face it names (winding may have been fixed).
    assert _corners(loaded.mesh.vertices[loaded.mesh.faces]) == _corners(vertices[faces[loaded.input_faces]])


def test_input_faces_count_every_body_of_a_scene_in_order() -> None:
    scene = trimesh.Scene()
    scene.add_geometry(box(), node_name="a")
    scene.add_geometry(
        box((0.02, 0.02, 0.02)),
        node_name="b",
        transform=trimesh.transformations.translation_matrix([0.3, 0, 0]),
    )
    loaded = load_mesh(export(scene, "glb"), "glb", max_faces=1000)
    assert loaded.n_input_faces == 24
    assert sorted(loaded.input_faces.tolist()) == list(range(24))


def test_flipped_faces_keep_their_input_index() -> None:
    data = export(with_flipped_faces(box(), np.array([2, 7])), "ply")
    loaded = load_mesh(data, "ply", max_faces=1000)
    assert loaded.mesh.is_winding_consistent
    assert loaded.input_faces.tolist() == list(range(12))
    assert loaded.mesh.volume > 0


def test_an_instancing_bomb_is_refused_from_the_scene_graph() -> None:
    data = instancing_bomb(instances=4000, subdivisions=3)  # 1,280 faces x 4,000 nodes
    assert len(data) < 600_000
    with pytest.raises(MeshError, match="5120000 faces, more than the limit of 200000"):
        load_mesh(data, "glb", max_faces=200_000)


def test_a_few_instances_under_the_limit_still_load() -> None:
    loaded = load_mesh(instancing_bomb(instances=3, subdivisions=1), "glb", max_faces=1000)
    assert loaded.n_input_faces == 3 * 80


def test_ascii_stl_loads_even_with_bytes_that_are_not_utf8() -> None:
    text = export(box(), "stl_ascii").replace(b"solid", b"solid \xff\xfe scan", 1)
    loaded = load_mesh(text, "stl", max_faces=1000)
    assert len(loaded.mesh.faces) == 12


def test_unreadable_files_are_refused_without_naming_exception_classes() -> None:
    with pytest.raises(MeshError) as caught:
        load_mesh(b"glTF" + bytes(range(200)), "glb", max_faces=1000)
    assert "Error" not in str(caught.value)


@pytest.mark.parametrize(("factor", "says"), [(1000.0, "millimetres"), (1e6, "millimetres"), (1e-3, "small")])
def test_meshes_in_another_unit_load_with_a_warning(factor: float, says: str) -> None:
    b = box()
    data = export(trimesh.Trimesh(b.vertices * factor, b.faces), "ply")
    loaded = load_mesh(data, "ply", max_faces=1000)
    assert len(loaded.warnings) == 1 and says in loaded.warnings[0]
    assert "metres" in loaded.warnings[0]


def test_a_mesh_in_metres_has_no_warning() -> None:
    assert load_mesh(export(box(), "ply"), "ply", max_faces=1000).warnings == ()
