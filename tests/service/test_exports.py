"""The grasp exports in the ecosystem's formats (API.md v3), each read back the way the other tool reads it:
graspnetAPI's GraspGroup indexing and gripper frame, moveit_msgs/Grasp's layout, acronym_tools' keys."""

from __future__ import annotations

import io
import json
import os

import h5py
import numpy as np
import pytest
import sample_meshes as sm
import trimesh

from gtp.gripper import FRANKA, PRESETS, ROBOTIQ_2F85
from gtp.hand import hand_of
from service.app.export import hand_posture
from service.cli import main


def store(client, name: str, gripper: str, mesh: trimesh.Trimesh | None = None, fmt: str = "stl") -> dict:
    mesh = sm.dumbbell() if mesh is None else mesh
    response = client.post(
        "/parts",
        files={"mesh": (f"m.{fmt}", sm.export(mesh, fmt))},
        data={"name": name, "grasps_per_part": 3, "gripper": gripper},
    )
    assert response.status_code == 201, response.text
    return response.json()


def stored_grasps(client, object_id: int) -> list[dict]:
    """The object's posed grasps, in export order (the v2 JSON export's)."""
    grasps = client.get(f"/objects/{object_id}/grasps").json()["grasps"]
    assert grasps and all(g["pose"] is not None for g in grasps)
    return grasps


# ---- graspnetAPI ----------------------------------------------------------------------------------
class GraspGroupRows:
    """graspnetAPI's GraspGroup accessors over a loaded (N, 17) array (GraspGroup.from_npy is np.load)."""

    def __init__(self, array: np.ndarray) -> None:
        self.grasp_group_array = array

    def scores(self) -> np.ndarray:
        return self.grasp_group_array[:, 0]

    def widths(self) -> np.ndarray:
        return self.grasp_group_array[:, 1]

    def heights(self) -> np.ndarray:
        return self.grasp_group_array[:, 2]

    def depths(self) -> np.ndarray:
        return self.grasp_group_array[:, 3]

    def rotation_matrices(self) -> np.ndarray:
        return self.grasp_group_array[:, 4:13].reshape((-1, 3, 3))

    def translations(self) -> np.ndarray:
        return self.grasp_group_array[:, 13:16]

    def object_ids(self) -> np.ndarray:
        return self.grasp_group_array[:, 16].astype(np.int32)


def graspnet_gripper_fingers(center, rotation, width, depth) -> list[np.ndarray]:
    """The (8, 3) corners of the two finger boxes of graspnetAPI's gripper mesh (plot_gripper_pro_max):
    in the grasp frame, fingers 0.004 thick, 0.004 high, reaching from 0.024 behind the centre to
    `depth` past it along x, their inner faces at y = -width/2 and +width/2."""
    finger, base, height = 0.004, 0.02, 0.004
    x = [-(base + finger), depth]
    left_y, right_y = [-width / 2 - finger, -width / 2], [width / 2, width / 2 + finger]
    z = [-height / 2, height / 2]
    boxes = []
    for y in (left_y, right_y):
        corners = np.array([[a, b, c] for a in x for b in y for c in z])
        boxes.append(corners @ np.asarray(rotation).T + center)
    return boxes


def test_graspnet_rows_put_the_contacts_between_graspnets_fingers_and_give_back_the_pose(client) -> None:
    franka_id = store(client, "dumbbell", "franka")["object"]["id"]
    robotiq_id = store(client, "capsule", "robotiq-2f85", sm.capsule())["object"]["id"]
    for object_id, hand in ((franka_id, FRANKA), (robotiq_id, ROBOTIQ_2F85)):
        grasps = stored_grasps(client, object_id)
        response = client.get(f"/objects/{object_id}/grasps", params={"format": "graspnet"})
        assert response.status_code == 200
        assert response.headers["content-type"] == "application/octet-stream"
        assert response.headers["X-Skipped-Without-Pose"] == "0"
        array = np.load(io.BytesIO(response.content))  # GraspGroup.from_npy
        assert array.dtype == np.float32 and array.shape == (len(grasps), 17)
        gg = GraspGroupRows(array)
        rotations, centres = gg.rotation_matrices().astype(np.float64), gg.translations().astype(np.float64)
        np.testing.assert_array_equal(gg.object_ids(), object_id)
        np.testing.assert_allclose(gg.heights(), hand.finger_width, rtol=1e-6)
        np.testing.assert_allclose(gg.scores(), [g["robust_quality"] for g in grasps], atol=1e-6)
        np.testing.assert_allclose(gg.widths(), [g["width"] for g in grasps], atol=1e-6)
        for g, rotation, centre, width, depth in zip(
            grasps, rotations, centres, gg.widths(), gg.depths(), strict=True
        ):
            np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-6)
            assert np.linalg.det(rotation) == pytest.approx(1.0, abs=1e-6)
            contacts = np.asarray(g["contacts"])
            local = (contacts - centre) @ rotation  # (2, 3) in graspnet's grasp frame
            # On the closing line (graspnet's y through t), one on each side, at the fingers' inner faces:
            # each contact within 3 mm (a pad is a patch; their midpoint is centred to 1.5 mm, docs/api.md).
            np.testing.assert_allclose(local[:, [0, 2]], 0.0, atol=3e-3)
            np.testing.assert_allclose(np.sort(local[:, 1]), [-width / 2, width / 2], atol=3e-3)
            left, right = graspnet_gripper_fingers(centre, rotation, width, depth)
            for contact, finger in zip(contacts[np.argsort(local[:, 1])], (left, right), strict=True):
                low, high = finger.min(axis=0), finger.max(axis=0)
                assert np.linalg.norm(contact - np.clip(contact, low, high)) < 3e-3  # touches its finger
            # The round trip to gtp's pose: closing x = graspnet y, approach z = graspnet x.
            pose = np.eye(4)
            pose[:3, :3] = rotation[:, [1, 2, 0]]
            pose[:3, 3] = centre - float(hand_of(hand).tcp_depth(width)) * rotation[:, 0]
            np.testing.assert_allclose(pose, g["pose"], atol=2e-6)


# ---- MoveIt ---------------------------------------------------------------------------------------
GRASP_KEYS = {
    "id", "grasp_pose", "grasp_quality", "pre_grasp_approach", "post_grasp_retreat", "pre_grasp_posture",
    "grasp_posture",
}  # fmt: skip


def matrix_of_quaternion(q: dict) -> np.ndarray:
    """The rotation of a geometry_msgs/Quaternion (x, y, z, w), written out."""
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def vector(v: dict) -> np.ndarray:
    return np.array([v["x"], v["y"], v["z"]])


def test_moveit_grasps_have_the_message_layout_the_stored_pose_and_the_hands_joints(client) -> None:
    for name, gripper, joints, prefix in (
        ("dumbbell", "franka", ["panda_finger_joint1", "panda_finger_joint2"], "panda_"),
        ("capsule", "robotiq-2f85", ["robotiq_85_left_knuckle_joint"], ""),
    ):
        mesh = sm.dumbbell() if gripper == "franka" else sm.capsule()
        object_id = store(client, name, gripper, mesh)["object"]["id"]
        hand = PRESETS[gripper]
        grasps = stored_grasps(client, object_id)
        params = {"format": "moveit", "joint_prefix": prefix}
        response = client.get(f"/objects/{object_id}/grasps", params=params)
        assert response.status_code == 200 and response.headers["X-Skipped-Without-Pose"] == "0"
        messages = response.json()
        assert len(messages) == len(grasps)
        for g, m in zip(grasps, messages, strict=True):
            assert set(m) == GRASP_KEYS and m["id"] == str(g["id"])
            assert m["grasp_pose"]["header"] == {"frame_id": f"object_{object_id}"}
            assert set(m["grasp_pose"]["pose"]) == {"position", "orientation"}
            q = m["grasp_pose"]["pose"]["orientation"]
            assert set(q) == {"x", "y", "z", "w"}
            assert np.linalg.norm([q["x"], q["y"], q["z"], q["w"]]) == pytest.approx(1.0, abs=1e-12)
            pose = np.eye(4)
            pose[:3, :3] = matrix_of_quaternion(q)
            pose[:3, 3] = vector(m["grasp_pose"]["pose"]["position"])
            np.testing.assert_allclose(pose, g["pose"], atol=1e-7)  # stored poses are rounded
            assert m["grasp_quality"] == pytest.approx(g["robust_quality"])
            approach, retreat = m["pre_grasp_approach"], m["post_grasp_retreat"]
            for move, sign in ((approach, 1.0), (retreat, -1.0)):
                assert set(move) == {"direction", "desired_distance", "min_distance"}
                assert move["direction"]["header"] == {"frame_id": f"object_{object_id}"}
                np.testing.assert_allclose(vector(move["direction"]["vector"]), sign * pose[:3, 2], atol=1e-9)
                assert move["desired_distance"] >= move["min_distance"] > 0
            for posture, width in (
                (m["pre_grasp_posture"], hand.max_opening),
                (m["grasp_posture"], g["width"]),
            ):
                assert set(posture) == {"joint_names", "points"} and posture["joint_names"] == joints
                assert len(posture["points"]) == 1 and set(posture["points"][0]) == {"positions"}
                assert posture["points"][0]["positions"] == hand_posture(gripper, width)[1]
        # A closed hand holds a narrower opening than the open one it approaches with.
        if gripper == "franka":
            assert messages[0]["pre_grasp_posture"]["points"][0]["positions"] == [0.04, 0.04]
            assert messages[0]["grasp_posture"]["points"][0]["positions"] == [grasps[0]["width"] / 2] * 2
        else:
            open_angle = messages[0]["pre_grasp_posture"]["points"][0]["positions"][0]
            closed_angle = messages[0]["grasp_posture"]["points"][0]["positions"][0]
            assert open_angle == pytest.approx(0.0) and 0.0 < closed_angle < 0.8
    framed = client.get(f"/objects/{object_id}/grasps", params={"format": "moveit", "frame_id": "mug"}).json()
    assert {m["grasp_pose"]["header"]["frame_id"] for m in framed} == {"mug"}


def test_hand_posture_names_the_descriptions_joints() -> None:
    assert hand_posture("franka", 0.03) == (["finger_joint1", "finger_joint2"], [0.015, 0.015])
    assert hand_posture("franka", 0.2) == (["finger_joint1", "finger_joint2"], [0.04, 0.04])
    names, (angle,) = hand_posture("robotiq-2f85", 0.0, prefix="left_")
    assert names == ["left_robotiq_85_left_knuckle_joint"] and angle == pytest.approx(0.8)
    assert hand_posture("long-fingers", 0.03) == ([], [])


# ---- ACRONYM ----------------------------------------------------------------------------------------
def acronym_load_mesh(filename: str, mesh_root_dir: str) -> trimesh.Trimesh:
    """acronym_tools.load_mesh for an .h5 file: object/file joined to the mesh folder, scaled by object/scale
    (h5py 3 reads the file name as bytes)."""
    with h5py.File(filename, "r") as data:
        mesh_fname = data["object/file"][()]
        mesh_scale = data["object/scale"][()]
    mesh_fname = mesh_fname.decode() if isinstance(mesh_fname, bytes) else mesh_fname
    return trimesh.load(os.path.join(mesh_root_dir, mesh_fname)).apply_scale(mesh_scale)


def test_acronym_file_loads_its_mesh_the_way_acronym_tools_does_and_names_its_gripper(
    client, tmp_path
) -> None:
    mesh = sm.dumbbell()
    object_id = store(client, "dumbbell", "franka", mesh)["object"]["id"]
    grasps = stored_grasps(client, object_id)
    h5 = tmp_path / "dumbbell.h5"
    h5.write_bytes(client.get(f"/objects/{object_id}/grasps", params={"format": "acronym"}).content)
    with h5py.File(h5, "r") as f:
        assert f["object/file"][()].decode() == "dumbbell.stl" and f["object/scale"][()] == 1.0
        assert f["gripper/type"][()].decode() == "panda"  # ACRONYM's name of the Franka Hand
        np.testing.assert_array_equal(f["gripper/configuration"][()], [0.04])
        transforms = np.array(f["grasps/transforms"])  # load_grasps' read of the poses
    # The user keeps the uploaded mesh by its name in a mesh folder, as ACRONYM keeps ShapeNet's.
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "dumbbell.stl").write_bytes(sm.export(mesh, "stl"))
    loaded = acronym_load_mesh(str(h5), str(tmp_path / "meshes"))
    contacts = np.array([g["contacts"] for g in grasps])  # (k, 2, 3)
    _, distance, _ = trimesh.proximity.closest_point(loaded, contacts.reshape(-1, 3))
    assert distance.max() < 1e-6  # the file's mesh, at its scale, is the grasps' mesh
    widths = np.linalg.norm(contacts[:, 1] - contacts[:, 0], axis=1)
    centres = transforms[:, :3, 3] + hand_of(FRANKA).tcp_depth(widths)[:, None] * transforms[:, :3, 2]
    # planned grasps are centred on their pad contacts to 1.5 mm (docs/api.md)
    np.testing.assert_allclose(centres, contacts.mean(axis=1), atol=1.5e-3)

    copy = store(client, "capsule", "robotiq-2f85", sm.capsule())["object"]["id"]
    with h5py.File(io.BytesIO(client.get(f"/objects/{copy}/grasps?format=acronym").content), "r") as f:
        assert f["gripper/type"][()].decode() == "robotiq-2f85"
        np.testing.assert_array_equal(f["gripper/configuration"][()], [0.0425])


def test_an_object_with_grasps_for_two_hands_exports_one_hand_at_a_time(client) -> None:
    object_id = store(client, "capsule", "franka", sm.capsule())["object"]["id"]
    other = store(client, "copy", "robotiq-2f85", sm.capsule(), fmt="ply")["object"]["id"]
    exported = client.get(f"/objects/{other}/grasps?format=acronym").content
    imported = client.post(f"/objects/{object_id}/grasps", files={"grasps": ("g.h5", exported)})
    assert imported.status_code == 201 and imported.json()["stored"] > 0
    mixed = client.get(f"/objects/{object_id}/grasps", params={"format": "acronym"})
    assert mixed.status_code == 422
    assert "franka, robotiq-2f85" in mixed.json()["detail"] and "gripper=" in mixed.json()["detail"]
    everything = client.get(f"/objects/{object_id}/grasps").json()["grasps"]
    for gripper in ("franka", "robotiq-2f85"):
        params = {"format": "acronym", "gripper": gripper}
        with h5py.File(io.BytesIO(client.get(f"/objects/{object_id}/grasps", params=params).content)) as f:
            ids = f["grasps/ids"][()].tolist()
            assert f["gripper/type"][()].decode() == {"franka": "panda"}.get(gripper, gripper)
        assert ids == [g["id"] for g in everything if g["gripper"] == gripper]
        rows = np.load(
            io.BytesIO(
                client.get(f"/objects/{object_id}/grasps", params={**params, "format": "graspnet"}).content
            )
        )
        assert len(rows) == len(ids)
    # graspnet and moveit rows carry each grasp's own hand.
    rows = np.load(io.BytesIO(client.get(f"/objects/{object_id}/grasps?format=graspnet").content))
    depth = {g: PRESETS[g].finger_z[1] - PRESETS[g].centre_depth for g in PRESETS}
    np.testing.assert_allclose(rows[:, 3], [depth[g["gripper"]] for g in everything], rtol=1e-6)
    moveit = client.get(f"/objects/{object_id}/grasps?format=moveit").json()
    assert {len(m["grasp_posture"]["joint_names"]) for m in moveit} == {1, 2}
    assert client.get(f"/objects/{object_id}/grasps", params={"gripper": "nope"}).status_code == 422


def test_cli_writes_the_graspnet_and_moveit_exports(
    client, database_url, monkeypatch, tmp_path, capsys
) -> None:
    monkeypatch.setenv("GTP_DATABASE_URL", database_url)
    object_id = store(client, "dumbbell", "franka")["object"]["id"]
    over_http = client.get(f"/objects/{object_id}/grasps?format=graspnet").content
    monkeypatch.chdir(tmp_path)
    assert main(["export", str(object_id), "--format", "graspnet"]) == 0
    np.testing.assert_array_equal(
        np.load(tmp_path / f"object-{object_id}.npy"), np.load(io.BytesIO(over_http))
    )
    capsys.readouterr()
    assert main(["export", str(object_id), "--format", "moveit", "--joint-prefix", "fr3_"]) == 0
    messages = json.loads(capsys.readouterr().out)
    assert (
        messages
        == client.get(
            f"/objects/{object_id}/grasps", params={"format": "moveit", "joint_prefix": "fr3_"}
        ).json()
    )
    assert messages[0]["grasp_posture"]["joint_names"] == ["fr3_finger_joint1", "fr3_finger_joint2"]
