"""POST /transfer: enough grasps for every query part, and as many matches as asked for."""

from __future__ import annotations

import numpy as np
import pytest
import sample_meshes as sm
import trimesh

from gtp.pipeline import MIN_GRASPS_PER_PART, MIN_GRASPS_PER_RESPONSE


def pitcher_body(diameter: float = 0.20, height: float = 0.22, wall: float = 0.006) -> trimesh.Trimesh:
    """A large open container, one part: a thin-walled cylinder with a floor, 0.2 m across."""
    outer = trimesh.creation.cylinder(radius=diameter / 2, height=height, sections=64)
    inner = trimesh.creation.cylinder(radius=diameter / 2 - wall, height=height, sections=64)
    inner.apply_translation([0.0, 0.0, wall])
    return outer.difference(inner)


@pytest.mark.xfail(
    strict=True,
    reason="with the grid-sampled cut and the real 2F-85 one part of the pitcher gets fewer than 8 planned "
    "grasps: the planner's rounds find too few collision-free poses whose pads land on that part",
)
def test_a_large_part_that_transfer_cannot_cover_is_topped_up_with_planned_grasps(client) -> None:
    # The only stored object is a small solid capsule: its grasps span 4 cm, nothing like a thin wall.
    client.post(
        "/parts",
        files={"mesh": ("capsule.stl", sm.export(sm.capsule(0.10, 0.02), "stl"))},
        data={"name": "capsule", "grasps_per_part": 16},
    )
    query = pitcher_body()
    response = client.post(
        "/transfer", files={"mesh": ("pitcher.stl", sm.export(query, "stl"))}, data={"max_grasps": 100}
    )
    assert response.status_code == 200
    body = response.json()
    grasps, stats = body["grasps"], body["stats"]
    carried = [g for g in grasps if g["origin"] != "planned"]
    planned = [g for g in grasps if g["origin"] == "planned"]
    assert stats["valid"] == len(carried) < MIN_GRASPS_PER_RESPONSE, "transfer alone falls short here"
    assert len(grasps) >= MIN_GRASPS_PER_RESPONSE
    assert stats["planned"] == len(planned) > 0
    for part in body["parts"]:
        assert sum(g["query_part"] == part["index"] for g in grasps) >= MIN_GRASPS_PER_PART
    for g in planned:
        assert g["source_part_id"] is None and g["fidelity"] is None
    # Every returned grasp is valid on the uploaded mesh: contacts on it, fits the gripper, antipodal.
    contacts = np.array([g["contacts"] for g in grasps])
    _, distance, _ = trimesh.proximity.closest_point(query, contacts.reshape(-1, 3))
    assert distance.max() < 1e-6
    widths = np.linalg.norm(contacts[:, 1] - contacts[:, 0], axis=1)
    assert np.all((widths > 0) & (widths <= 0.085))
    assert all(g["quality"] > 0 for g in grasps)


def test_gtp_ranking_gives_as_many_matches_as_top_k_asks(client) -> None:
    meshes = [sm.capsule(0.06 + 0.01 * i, 0.015 + 0.002 * i) for i in range(8)]
    meshes += [sm.box((0.03 + 0.01 * i, 0.04, 0.08)) for i in range(4)]
    for i, mesh in enumerate(meshes):
        client.post(
            "/parts",
            files={"mesh": (f"m{i}.stl", sm.export(mesh, "stl"))},
            data={"name": f"object {i}", "grasps_per_part": 2},
        )
    stored = len(client.get("/parts", params={"limit": 1000}).json())
    assert stored >= 10
    for method in ("gtp", "paper"):
        response = client.post(
            "/transfer",
            files={"mesh": ("q.stl", sm.export(sm.capsule(0.11, 0.021), "stl"))},
            data={"top_k": 10, "method": method},
        )
        assert response.status_code == 200
        for part in response.json()["parts"]:
            assert len(part["matches"]) == 10, method
            assert len({m["part_id"] for m in part["matches"]}) == 10
