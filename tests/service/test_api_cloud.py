"""POST /grasps with a point cloud or a depth image instead of a mesh (API.md v3): grasps that hold on the
full object as POST /grasps/evaluate scores them, the view's plane and points in the answer, and 4xx
problems for views that cannot be used."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from gtp.depth_render import on_table, standard_view
from gtp.pointfile import write_ply_points, write_png16
from gtp.rays import RayCaster

# The repository's real meshes (examples/meshes, with their licences).
EXAMPLE_MESHES = Path(__file__).resolve().parents[2] / "examples" / "meshes"


@pytest.fixture(scope="module")
def scene():
    mesh = on_table(trimesh.load(EXAMPLE_MESHES / "gz_coke_can.ply", force="mesh"))
    view = standard_view(mesh, 0, caster=RayCaster(mesh))
    buffer = io.BytesIO()
    mesh.export(buffer, file_type="ply")
    return mesh, view, buffer.getvalue()


def _held_on_the_full_mesh(client, mesh_bytes: bytes, grasps: list[dict]) -> float:
    poses = json.dumps([g["pose"] for g in grasps])
    scored = client.post(
        "/grasps/evaluate",
        files={"mesh": ("can.ply", mesh_bytes)},
        data={"poses": poses, "gripper": "franka"},
    )
    assert scored.status_code == 200, scored.text
    return float(np.mean([s["valid"] for s in scored.json()["grasps"]]))


def test_a_cloud_gets_grasps_that_hold_on_the_full_object(client, scene) -> None:
    mesh, view, mesh_bytes = scene
    cloud = write_ply_points(view.points())
    data = {"n": 12, "gripper": "franka", "viewpoint": json.dumps(view.viewpoint.tolist())}
    response = client.post("/grasps", files={"cloud": ("view.ply", cloud)}, data=data)
    assert response.status_code == 200, response.text
    body = response.json()
    assert len(body["grasps"]) >= 10
    observed = body["observed"]
    assert observed["points"] == len(view.points())
    plane = np.array(observed["support_plane"])
    assert plane[:3] @ [0.0, 0.0, 1.0] > 0.9998 and abs(plane[3]) < 0.002  # the table, normal up
    points = np.array(observed["object_points"])
    assert points[:, 2].min() > 0.005 and np.all(np.abs(points[:, :2]) < 0.07)  # on the can, off the table
    assert _held_on_the_full_mesh(client, mesh_bytes, body["grasps"]) >= 0.8
    for grasp in body["grasps"]:
        assert np.asarray(grasp["pose"])[:3, 3] @ plane[:3] + plane[3] > 0  # the flange over the table


def test_a_depth_image_with_intrinsics_gets_grasps_too(client, scene) -> None:
    _, view, mesh_bytes = scene
    png = write_png16(np.round(view.depth * 1000).astype(np.uint16))
    camera = view.intrinsics
    data = {
        "n": 12,
        "gripper": "franka",
        "intrinsics": json.dumps({"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy}),
        "extrinsics": json.dumps(view.extrinsics.tolist()),
    }
    response = client.post("/grasps", files={"depth": ("view.png", png)}, data=data)
    assert response.status_code == 200, response.text
    body = response.json()
    assert len(body["grasps"]) >= 10
    assert _held_on_the_full_mesh(client, mesh_bytes, body["grasps"]) >= 0.8


def _npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


def test_views_that_cannot_be_used_are_refused_with_what_to_change(client, scene) -> None:
    _, view, mesh_bytes = scene
    points = view.points()
    broken = points.copy()
    broken[3] = np.nan
    camera = json.dumps(view.viewpoint.tolist())
    cases = [
        ({"cloud": ("c.ply", write_ply_points(np.zeros((0, 3))))}, {}, 422, "empty"),
        ({"cloud": ("c.npy", _npy(broken))}, {}, 422, "NaN or Inf"),
        ({"cloud": ("c.npy", _npy(points * 1000))}, {}, 422, "millimetres"),
        (
            {"cloud": ("c.npy", _npy(points[points[:, 2] < 0.003]))},
            {"viewpoint": camera},
            422,
            "nothing stands",
        ),
        ({"cloud": ("c.las", b"abc")}, {}, 415, ".ply, .pcd, .npy or .xyz"),
        ({"depth": ("d.png", write_png16(np.ones((4, 4), dtype=np.uint16)))}, {}, 422, "intrinsics"),
        ({}, {"n": 4}, 422, "a point cloud (field 'cloud')"),
        ({"mesh": ("m.ply", mesh_bytes), "cloud": ("c.npy", _npy(points))}, {}, 422, "not both"),
        ({"cloud": ("c.npy", _npy(points))}, {"support_plane": "[0, 0, 0, 1]"}, 422, "non-zero normal"),
    ]
    for files, data, status, says in cases:
        response = client.post("/grasps", files=files or None, data=data)
        assert response.status_code == status, (says, response.text)
        problem = response.json()
        assert response.headers["content-type"].startswith("application/problem+json")
        assert says in problem["detail"], (says, problem["detail"])


def test_segment_of_a_cloud_labels_every_object_point(client, scene) -> None:
    mesh, view, _ = scene
    data = {"viewpoint": json.dumps(view.viewpoint.tolist())}
    response = client.post("/segment", files={"cloud": ("view.npy", _npy(view.points()))}, data=data)
    assert response.status_code == 200, response.text
    body = response.json()
    points = np.array(body["observed"]["object_points"])
    assert len(body["labels"]) == len(points)
    assert sum(p["n_faces"] for p in body["parts"]) == len(points)
    assert set(body["labels"]) <= {p["index"] for p in body["parts"]}
    # the completed parts cover the can: its full extent lies within the parts' reach
    centre = np.mean([p["superquadric"]["translation"] for p in body["parts"]], axis=0)
    assert np.linalg.norm(centre - mesh.bounds.mean(axis=0)) < 0.03
