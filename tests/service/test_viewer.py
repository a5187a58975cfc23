"""The viewer pages as HTML and the figures they embed (the browser test draws them)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import sample_meshes as sm

from service.api import scene


def _figure(html: str) -> dict:
    match = re.search(r'<script id="figure" type="application/json">(.*?)</script>', html, re.S)
    assert match, "the page embeds no figure"
    return json.loads(match.group(1).replace("<\\/", "</"))


@pytest.fixture()
def stored(client) -> dict:
    files = {"mesh": ("dumbbell.stl", sm.export(sm.dumbbell(), "stl"))}
    response = client.post("/parts", files=files, data={"name": "dumb</script>bell", "grasps_per_part": 6})
    assert response.status_code == 201
    return response.json()


def test_object_view_draws_every_part_and_every_stored_grasp(client, stored) -> None:
    response = client.get(f"/objects/{stored['object']['id']}/view")
    assert response.status_code == 200 and response.headers["content-type"].startswith("text/html")
    assert "/assets/plotly.min.js" in response.text and "cdn" not in response.text.lower()
    figure = _figure(response.text)
    surfaces = [t for t in figure["data"] if t["type"] == "mesh3d"]
    assert len(surfaces) == len(stored["parts"])
    lines = [t for t in figure["data"] if t.get("mode") == "lines"]
    # Since main's robot grasps every stored grasp carries a pose, drawn as a gripper outline too.
    jaws = [t for t in lines if not t["name"].endswith("gripper at pose")]
    outlines = [t for t in lines if t["name"].endswith("gripper at pose")]
    n_grasps = sum(p["n_grasps"] for p in stored["parts"])
    assert len(jaws) == 1 and len(jaws[0]["x"]) == 3 * n_grasps  # two contacts and a break per grasp
    assert len(outlines) == 1
    assert "&lt;/script&gt;" in response.text  # the name is escaped in the title, not closing the script


def test_object_view_of_an_unknown_object_is_404(client) -> None:
    response = client.get("/objects/999999/view")
    assert response.status_code == 404
    assert "GET /objects" in response.json()["detail"]


def test_view_index_links_every_object(client, stored) -> None:
    page = client.get("/view").text
    assert f"/objects/{stored['object']['id']}/view" in page


def test_transfer_view_takes_the_fields_of_post_transfer(client, stored) -> None:
    form = client.get("/view/transfer").text
    assert 'action="/transfer/view"' in form and 'name="mesh"' in form
    files = {"mesh": ("capsule.stl", sm.export(sm.capsule(), "stl"))}
    response = client.post("/transfer/view", files=files, data={"max_grasps": 7, "method": "paper"})
    assert response.status_code == 200
    figure = _figure(response.text)
    scenes = {t.get("scene") for t in figure["data"]}
    assert scenes == {"scene", "scene2"}  # the query on the left, the matched stored parts on the right
    assert f"/objects/{stored['object']['id']}/view" in response.text  # the match table links the source


def test_transfer_view_keeps_only_the_grasps_of_a_task_as_post_transfer_does(client, stored) -> None:
    assert 'name="task"' in client.get("/view/transfer").text
    files = {"mesh": ("capsule.stl", sm.export(sm.capsule(), "stl"))}
    untagged = client.post("/transfer", files=files, data={"task": "pour"}).json()
    assert untagged["grasps"] == []  # nothing stored carries the tag: no grasps, and no planned top-up
    response = client.post("/transfer/view", files=files, data={"task": "pour"})
    assert response.status_code == 200
    shown = [t for t in _figure(response.text)["data"] if t.get("scene") == "scene"]
    everything = [t for t in _figure(client.post("/transfer/view", files=files).text)["data"]
                  if t.get("scene") == "scene"]  # fmt: skip
    assert len(shown) < len(everything)  # the view drew the query without the untagged grasps


def test_transfer_view_refuses_what_post_transfer_refuses(client) -> None:
    response = client.post("/transfer/view", files={"mesh": ("a.txt", b"hello")})
    assert response.status_code == 415
    response = client.post("/transfer/view", files={"mesh": ("a.stl", b"")})
    assert response.status_code == 422


def test_a_posed_grasp_gets_a_gripper_outline_around_its_contacts() -> None:
    pose = np.eye(4)
    pose[:3, 3] = [0.0, 0.0, -0.1]  # flange 0.1 below the grasp centre, approaching along +z
    grasp = {"contacts": [[-0.02, 0, 0], [0.02, 0, 0]], "width": 0.04, "quality": 0.9, "pose": pose.tolist()}
    bare = {"contacts": [[0, -0.01, 0], [0, 0.01, 0]], "width": 0.02, "quality": 0.5}
    traces = scene.grasp_traces([grasp, bare], "grasps", ["a", "b"])
    assert len(traces) == 2  # the jaw segments, and one outline for the one grasp with a pose
    outline = np.array([traces[1]["x"], traces[1]["y"], traces[1]["z"]], dtype=float).T
    fingers = outline[:4]
    assert np.allclose(np.abs(fingers[:, 0]), 0.02)  # fingers open to the grasp's width
    assert fingers[0, 2] > 0 > fingers[1, 2]  # they reach past the contacts from the palm's side
