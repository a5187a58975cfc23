"""POST /segment, /grasps and /transfer: what a client gets back for a mesh."""

from __future__ import annotations

import numpy as np
import pytest
import sample_meshes as sm
import trimesh


def on_surface(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """(n,) float distance from each point to the nearest triangle of the mesh."""
    points = np.asarray(points, dtype=np.float64)
    triangles = np.asarray(mesh.triangles)  # (f, 3, 3)
    n, f = len(points), len(triangles)
    closest = trimesh.triangles.closest_point(np.tile(triangles, (n, 1, 1)), np.repeat(points, f, axis=0))
    return np.linalg.norm(closest - np.repeat(points, f, axis=0), axis=1).reshape(n, f).min(axis=1)


def test_segment_labels_every_face(client, capsule_stl) -> None:
    response = client.post("/segment", files={"mesh": ("c.stl", capsule_stl)})
    assert response.status_code == 200
    body = response.json()
    n_faces = len(sm.capsule().faces)
    assert len(body["labels"]) == n_faces
    indices = [p["index"] for p in body["parts"]]
    assert indices == list(range(len(indices)))
    assert set(body["labels"]) <= set(indices)
    assert sum(p["n_faces"] for p in body["parts"]) == n_faces
    assert body["watertight"] is True


def test_segment_is_deterministic(client, capsule_stl) -> None:
    first = client.post("/segment", files={"mesh": ("c.stl", capsule_stl)}).json()
    second = client.post("/segment", files={"mesh": ("c.stl", capsule_stl)}).json()
    assert first == second


def test_grasps_are_valid_on_the_uploaded_mesh(client) -> None:
    mesh = sm.capsule()
    data = sm.export(mesh, "ply")
    response = client.post(
        "/grasps", files={"mesh": ("c.ply", data)}, data={"n": 12, "gripper_width": 0.05, "mu": 0.4}
    )
    assert response.status_code == 200
    body = response.json()
    grasps = body["grasps"]
    assert 0 < len(grasps) <= 12
    assert body["stats"]["valid"] == len(grasps)
    assert body["stats"]["attempted"] >= len(grasps)
    assert "total" in body["stats"]["timing_ms"]
    quality = [g["quality"] for g in grasps]
    assert quality == sorted(quality, reverse=True)
    contacts = np.array([g["contacts"] for g in grasps])  # (k, 2, 3)
    assert on_surface(mesh, contacts.reshape(-1, 3)).max() < 1e-6
    widths = np.linalg.norm(contacts[:, 1] - contacts[:, 0], axis=1)
    assert np.allclose(widths, [g["width"] for g in grasps])
    assert np.all((widths > 0) & (widths <= 0.05))
    assert all(0 < q <= 1 for q in quality)


def test_grasps_on_an_open_mesh(client) -> None:
    response = client.post("/grasps", files={"mesh": ("o.ply", sm.open_box())}, data={"n": 4})
    assert response.status_code == 200
    assert response.json()["watertight"] is False


def test_transfer_on_an_empty_store_plans_directly(client, capsule_stl) -> None:
    response = client.post("/transfer", files={"mesh": ("c.stl", capsule_stl)}, data={"max_grasps": 10})
    assert response.status_code == 200
    body = response.json()
    assert body["stats"]["attempted"] == 0 and body["stats"]["valid"] == 0
    assert set(body["stats"]["timing_ms"]) >= {"segment", "match", "transfer", "total"}
    assert all(p["matches"] == [] for p in body["parts"])
    assert 0 < len(body["grasps"]) <= 10
    for grasp in body["grasps"]:
        assert grasp["origin"] == "planned"
        assert grasp["source_part_id"] is None and grasp["source_grasp_id"] is None


@pytest.mark.parametrize("method", ["gtp", "paper"])
def test_transfer_carries_stored_grasps_over(client, method) -> None:
    stored = client.post(
        "/parts",
        files={"mesh": ("long.stl", sm.export(sm.capsule(0.10, 0.02), "stl"))},
        data={"name": "long capsule", "grasps_per_part": 16},
    ).json()
    stored_parts = {p["id"] for p in stored["parts"]}
    query = sm.capsule(0.12, 0.022)
    response = client.post(
        "/transfer",
        files={"mesh": ("q.stl", sm.export(query, "stl"))},
        data={"top_k": 2, "max_grasps": 30, "method": method},
    )
    assert response.status_code == 200
    body = response.json()
    for part in body["parts"]:
        assert part["matches"], "every query part is matched against the stored parts"
        for match in part["matches"]:
            assert match["part_id"] in stored_parts
            assert match["object_id"] == stored["object"]["id"]
            assert match["object_name"] == "long capsule"
            # The study's volume difference lies in [0, 1]; gtp's adds size and shape terms.
            assert 0 <= match["distance"] <= (1 if method == "paper" else 3)
        distances = [m["distance"] for m in part["matches"]]
        assert distances == sorted(distances)
    stats = body["stats"]
    assert stats["attempted"] > 0
    assert 0 <= stats["valid"] <= stats["attempted"]
    if method == "gtp":
        # A capsule's grasps carried onto a slightly larger capsule land almost without loss.
        assert stats["valid"] >= 0.9 * stats["attempted"]
    grasps = body["grasps"]
    assert len(grasps) <= 30
    quality = [g["quality"] for g in grasps]
    assert quality == sorted(quality, reverse=True)
    transferred = [g for g in grasps if g["origin"] == "transferred"]
    assert len(transferred) <= stats["valid"]
    for grasp in transferred:
        source = client.get(f"/parts/{grasp['source_part_id']}").json()
        assert grasp["source_grasp_id"] in {g["id"] for g in source["grasps"]}
    contacts = np.array([g["contacts"] for g in grasps]).reshape(-1, 3)
    if len(contacts):
        assert on_surface(query, contacts).max() < 1e-5
    assert all(0 < g["width"] <= 0.085 and 0 < g["quality"] <= 1 for g in grasps)


def test_transfer_leaves_excluded_objects_out(client, capsule_stl) -> None:
    a = client.post(
        "/parts", files={"mesh": ("a.stl", capsule_stl)}, data={"name": "a", "grasps_per_part": 4}
    )
    b = client.post(
        "/parts",
        files={"mesh": ("b.ply", sm.export(sm.box(), "ply"))},
        data={"name": "b", "grasps_per_part": 4},
    )
    a_id, b_id = a.json()["object"]["id"], b.json()["object"]["id"]
    body = client.post(
        "/transfer",
        files={"mesh": ("q.stl", capsule_stl)},
        data={"exclude_object_id": [a_id], "max_grasps": 5},
    ).json()
    assert {m["object_id"] for p in body["parts"] for m in p["matches"]} == {b_id}
    body = client.post(
        "/transfer",
        files={"mesh": ("q.stl", capsule_stl)},
        data={"exclude_object_id": [a_id, b_id], "max_grasps": 5},
    ).json()
    assert all(p["matches"] == [] for p in body["parts"])
    assert all(g["origin"] == "planned" for g in body["grasps"])


def test_ranking_sees_parts_stored_and_deleted_after_start(client, capsule_stl) -> None:
    def matched_objects() -> set[int]:
        body = client.post("/transfer", files={"mesh": ("q.stl", capsule_stl)}, data={"max_grasps": 2}).json()
        return {m["object_id"] for p in body["parts"] for m in p["matches"]}

    assert matched_objects() == set()
    stored = client.post(
        "/parts", files={"mesh": ("a.stl", capsule_stl)}, data={"name": "a", "grasps_per_part": 2}
    )
    object_id = stored.json()["object"]["id"]
    assert matched_objects() == {object_id}
    client.delete(f"/objects/{object_id}")
    assert matched_objects() == set()


def test_ranking_sees_writes_of_another_replica(make_client, capsule_stl) -> None:
    reader, writer = make_client(), make_client()
    query = {"mesh": ("q.stl", capsule_stl)}
    assert reader.post("/transfer", files=query, data={"max_grasps": 2}).json()["stats"]["attempted"] == 0
    writer.post("/parts", files={"mesh": ("a.stl", capsule_stl)}, data={"name": "a", "grasps_per_part": 4})
    body = reader.post("/transfer", files=query, data={"max_grasps": 2}).json()
    assert all(p["matches"] for p in body["parts"])


@pytest.mark.parametrize("endpoint", ["/segment", "/grasps", "/transfer"])
def test_compute_endpoints_store_nothing(client, capsule_stl, endpoint) -> None:
    assert client.post(endpoint, files={"mesh": ("c.stl", capsule_stl)}, data={"n": 2}).status_code == 200
    assert client.get("/health").json()["objects"] == 0


def test_openapi_and_docs_are_served(client) -> None:
    spec = client.get("/openapi.json").json()
    assert {"/parts", "/transfer", "/segment", "/grasps", "/objects/{object_id}"} <= set(spec["paths"])
    assert client.get("/docs").status_code == 200
