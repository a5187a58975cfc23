"""A user's hand from its URDF over HTTP: POST /grippers, then used by /grasps, /parts and /transfer.

The hand is a two-box parallel gripper written as a URDF here: a palm box and two finger links (meshes in
a package:// folder) on prismatic joints, the right one mimicking the left. Its grasps are checked
against the hand's geometry as this file builds it, not with gtp's hand code.
"""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest
import sample_meshes as sm
import trimesh

PALM = (0.12, 0.04, 0.04)  # x, y, z; from z = 0 to 0.04
FINGER = (0.01, 0.02, 0.06)  # along x, y, z; from z = 0.04 to 0.10, inner face at x = -+q
OPEN, CLOSED = 0.04, 0.0  # joint values: pad separation 2q, so 80 mm open


def urdf(finger_mesh: str = "package://boxhand/meshes/finger.stl", right_axis: str = "1 0 0") -> str:
    palm = " ".join(map(str, PALM))
    return f"""<?xml version="1.0"?>
<robot name="boxhand">
  <link name="palm">
    <collision><origin xyz="0 0 0.02"/><geometry><box size="{palm}"/></geometry></collision>
  </link>
  <link name="left_finger">
    <collision><origin xyz="-0.005 0 0.03"/><geometry><mesh filename="{finger_mesh}"/></geometry></collision>
  </link>
  <link name="right_finger">
    <collision><origin xyz="0.005 0 0.03"/><geometry><mesh filename="{finger_mesh}"/></geometry></collision>
  </link>
  <joint name="left_slide" type="prismatic">
    <parent link="palm"/><child link="left_finger"/><origin xyz="0 0 0.04"/><axis xyz="-1 0 0"/>
    <limit lower="0" upper="0.04" effort="50" velocity="0.1"/>
  </joint>
  <joint name="right_slide" type="prismatic">
    <parent link="palm"/><child link="right_finger"/><origin xyz="0 0 0.04"/><axis xyz="{right_axis}"/>
    <limit lower="0" upper="0.04" effort="50" velocity="0.1"/><mimic joint="left_slide" multiplier="1"/>
  </joint>
</robot>
"""


def archive(text: str | None = None, meshes: bool = True) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as zf:
        zf.writestr("boxhand/urdf/boxhand.urdf", text or urdf())
        if meshes:
            zf.writestr("boxhand/meshes/finger.stl", sm.export(trimesh.creation.box(FINGER), "stl"))
    return buffer.getvalue()


def spec(**changes: object) -> str:
    base = {
        "name": "boxhand",
        "base_link": "palm",
        "finger_joint": "left_slide",
        "pad_links": ["left_finger", "right_finger"],
        "open": OPEN,
        "closed": CLOSED,
        "max_force": 40.0,
    }
    return json.dumps({**base, **changes})


def post_hand(client, data: bytes | None = None, text: str | None = None):
    files = {"archive": ("boxhand.zip", data or archive(), "application/zip")}
    return client.post("/grippers", files=files, data={"spec": text or spec()})


def hand_hits(mesh: trimesh.Trimesh, pose: np.ndarray, width: float) -> bool:
    """The box hand at this pose and pad separation (the palm and both fingers) meets the mesh."""
    manager = trimesh.collision.CollisionManager()
    manager.add_object(
        "palm", trimesh.creation.box(PALM), pose @ trimesh.transformations.translation_matrix([0, 0, 0.02])
    )
    for s in (-1.0, 1.0):
        centre = [s * (width / 2 + FINGER[0] / 2 + 0.0012), 0.0, 0.07]  # a hair outside the contact
        manager.add_object(
            f"f{s}", trimesh.creation.box(FINGER), pose @ trimesh.transformations.translation_matrix(centre)
        )
    return bool(manager.in_collision_single(mesh))


def test_a_stored_urdf_hand_plans_grasps_that_its_own_geometry_allows(client) -> None:
    stored = post_hand(client)
    assert stored.status_code == 201, stored.text
    body = stored.json()
    assert body["name"] == "boxhand" and body["hand"] == "boxhand"
    assert body["max_opening"] == pytest.approx(2 * OPEN, abs=1e-6)
    assert body["tcp_depth"]["open"] == pytest.approx(0.07, abs=1e-6)  # the pads' midpoint
    assert body["finger_joint"] == "left_slide" and body["max_force"] == 40.0
    assert {g["name"] for g in client.get("/grippers").json()["grippers"]} == {
        "franka",
        "robotiq-2f85",
        "boxhand",
    }
    assert client.get("/grippers/boxhand").json()["pad_links"] == ["left_finger", "right_finger"]

    mesh = sm.box((0.03, 0.05, 0.08))
    answer = client.post(
        "/grasps", files={"mesh": ("box.stl", sm.export(mesh, "stl"))}, data={"gripper": "boxhand", "n": "12"}
    )
    assert answer.status_code == 200, answer.text
    grasps = answer.json()["grasps"]
    assert len(grasps) >= 6
    for g in grasps:
        pose, contacts = np.array(g["pose"]), np.array(g["contacts"])
        assert g["width"] <= 2 * OPEN + 1e-6
        local = (contacts - pose[:3, 3]) @ pose[:3, :3]  # contacts in the gripper frame
        assert np.all(np.abs(local[:, 1]) <= FINGER[1] / 2 + 1e-3)  # on the pads' width
        assert np.all((local[:, 2] >= 0.04 - 1e-3) & (local[:, 2] <= 0.10 + 1e-3))  # within their length
        assert not hand_hits(mesh, pose, g["width"])


def test_a_stored_urdf_hand_is_used_by_store_and_transfer(client) -> None:
    assert post_hand(client).status_code == 201
    capsule = sm.export(sm.capsule(), "stl")
    stored = client.post(
        "/parts",
        files={"mesh": ("capsule.stl", capsule)},
        data={"gripper": "boxhand", "grasps_per_part": "8", "name": "capsule"},
    )
    assert stored.status_code == 201, stored.text
    moved = sm.capsule().apply_translation([0.3, 0.0, 0.0])
    answer = client.post(
        "/transfer", files={"mesh": ("query.stl", sm.export(moved, "stl"))}, data={"gripper": "boxhand"}
    )
    assert answer.status_code == 200, answer.text
    grasps = answer.json()["grasps"]
    assert any(g["source_grasp_id"] is not None for g in grasps)
    assert all(g["width"] <= 2 * OPEN + 1e-6 for g in grasps)
    # a hand that stored grasps were planned for stays until those objects go
    assert client.delete("/grippers/boxhand").status_code == 409
    assert client.delete(f"/objects/{stored.json()['object']['id']}").status_code == 204
    assert client.delete("/grippers/boxhand").status_code == 204
    gone = client.post("/grasps", files={"mesh": ("capsule.stl", capsule)}, data={"gripper": "boxhand"})
    assert gone.status_code == 422 and "boxhand" in gone.json()["detail"]


@pytest.mark.parametrize(
    ("data", "text", "says"),
    [
        (b"not a zip", None, "not a zip"),
        (archive(meshes=False), None, "finger.stl"),
        (archive("<robot name='x'><link name=", True), None, "URDF"),
        (None, spec(pad_links=["left_finger", "wrist"]), "wrist"),
        (None, spec(finger_joint="elbow"), "elbow"),
        (None, spec(base_link="tool0"), "tool0"),
        (None, spec(open=0.06), "outside its limits"),
        (archive(urdf(right_axis="-1 0 0")), None, "come closer"),
        (None, spec(frame=[[0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]), "face each other"),
        (None, spec(name="franka"), "preset"),
        (None, spec(pad_links=["left_finger"]), "two link names"),
    ],
)
def test_a_hand_that_cannot_be_used_is_refused_with_what_to_change(client, data, text, says) -> None:
    answer = post_hand(client, data, text)
    assert answer.status_code == 422, answer.text
    assert says in answer.json()["detail"]
    assert {g["name"] for g in client.get("/grippers").json()["grippers"]} == {"franka", "robotiq-2f85"}


def test_a_hand_name_is_taken_once_and_presets_stay(client) -> None:
    assert post_hand(client).status_code == 201
    again = post_hand(client)
    assert again.status_code == 409 and "boxhand" in again.json()["detail"]
    assert client.delete("/grippers/franka").status_code == 409
    assert client.delete("/grippers/nothing").status_code == 404
    assert client.get("/grippers/nothing").status_code == 404


def hand_lowest_z(pose: np.ndarray, width: float) -> float:
    """The lowest z of the box hand (palm and both fingers at this pad separation) at the pose."""
    boxes = [trimesh.creation.box(PALM, trimesh.transformations.translation_matrix([0, 0, 0.02]))]
    for s in (-1.0, 1.0):
        centre = [s * (width / 2 + FINGER[0] / 2), 0.0, 0.07]
        boxes.append(trimesh.creation.box(FINGER, trimesh.transformations.translation_matrix(centre)))
    return min(float((b.vertices @ pose[:3, :3].T + pose[:3, 3])[:, 2].min()) for b in boxes)


def test_a_support_plane_keeps_every_link_of_the_hand_above_the_table(client) -> None:
    assert post_hand(client).status_code == 201
    standing = sm.box((0.03, 0.05, 0.08)).apply_translation([0.0, 0.0, 0.04])  # on the plane z = 0
    files = {"mesh": ("box.stl", sm.export(standing, "stl"))}
    free = client.post("/grasps", files=files, data={"gripper": "boxhand", "n": "24"}).json()["grasps"]
    # without the table the hand reaches below it on some grasps (so the plane has work to do)
    assert min(hand_lowest_z(np.array(g["pose"]), g["width"]) for g in free) < -0.005
    for route in ("/grasps", "/transfer"):
        answer = client.post(route, files=files, data={"gripper": "boxhand", "support_plane": "[0, 0, 2, 0]"})
        assert answer.status_code == 200, answer.text
        grasps = answer.json()["grasps"]
        assert len(grasps) >= 4
        for g in grasps:
            assert hand_lowest_z(np.array(g["pose"]), g["width"]) > -0.0015
            assert g["opening"] == pytest.approx(2 * OPEN, abs=1e-6)
    # a pose that crosses the table is not collision free when the table is given
    crossing = [
        np.array(g["pose"]).tolist() for g in free if hand_lowest_z(np.array(g["pose"]), g["width"]) < -0.005
    ]
    checked = client.post(
        "/grasps/evaluate",
        files=files,
        data={"gripper": "boxhand", "poses": json.dumps(crossing), "support_plane": "[0, 0, 1, 0]"},
    ).json()["grasps"]
    assert not any(g["collision_free"] for g in checked)
    for bad in ("[0, 0, 0, 1]", "[0, 0, 1]", '"table"', "[0, 0, 1, NaN]"):
        refused = client.post("/grasps", files=files, data={"support_plane": bad})
        assert refused.status_code == 422 and "support_plane" in refused.json()["detail"]
