"""POST /grasps/simulate (API v3, physics trials) and `gtp simulate --mesh`: one answer per pose, in order."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from gtp.gripper import FRANKA
from service.cli import main

pytest.importorskip("mujoco", reason="the physics trials need the sim extra")
pytest.importorskip("pybullet", reason="the physics trials need the sim extra")

from gtp.hand_mjcf import HANDS_DIR  # noqa: E402

pytestmark = pytest.mark.skipif(
    not (HANDS_DIR / "franka_hand" / "franka_hand.xacro").exists(),
    reason=f"the Franka Hand's description is not in {HANDS_DIR}",
)


def box_stl() -> bytes:
    return trimesh.creation.box(extents=(0.04, 0.04, 0.06)).export(file_type="stl")


def poses() -> list[list[list[float]]]:
    """The grasp centre at the box's centre (holds), and the hand half a metre beside it (closes on air)."""
    held = np.eye(4)
    held[2, 3] = -FRANKA.centre_depth
    beside = held.copy()
    beside[0, 3] = 0.5
    return [held.tolist(), beside.tolist()]


def test_simulate_answers_each_pose_in_order_with_the_engine_and_protocol(client) -> None:
    # pads' friction 2 * 0.5 * 10 N (the trial's grip per finger) against 0.3 kg * (g + the shake's 9.5 m/s2)
    data = {"poses": json.dumps(poses()), "gripper": "franka", "mass": "0.3", "friction": "0.5"}
    response = client.post("/grasps/simulate", files={"mesh": ("box.stl", box_stl())}, data=data)
    assert response.status_code == 200, response.text
    body = response.json()
    held, beside = body["results"]
    assert held["success"] and held["closed"] and not held["start_collision"]
    assert held["slip_m"] < 0.005 and held["turn_deg"] < 2
    assert not beside["success"] and not beside["closed"] and beside["slip_m"] is None
    assert body["stats"]["engine"] == "mujoco" and body["stats"]["protocol"] == "acronym"
    assert body["stats"]["ms_per_trial"] > 0 and body["stats"]["trials"] == 2


def test_mass_and_friction_decide_the_outcome(client) -> None:
    files = {"mesh": ("box.stl", box_stl())}
    heavy = {"poses": json.dumps(poses()[:1]), "gripper": "franka", "mass": "20", "friction": "0.5"}
    assert client.post("/grasps/simulate", files=files, data=heavy).json()["results"][0]["success"] is False
    slippery = {"poses": json.dumps(poses()[:1]), "gripper": "franka", "mass": "0.3", "friction": "0.05"}
    answer = client.post("/grasps/simulate", files=files, data=slippery).json()
    assert answer["results"][0]["success"] is False


def test_the_engine_can_be_chosen_and_repeated_noisy_trials_are_counted(client) -> None:
    data = {
        "poses": json.dumps(poses()[:1]), "gripper": "franka", "mass": "0.5", "engine": "pybullet",
        "trials": "3", "pose_noise_mm": "1", "pose_noise_deg": "1",
    }  # fmt: skip
    body = client.post("/grasps/simulate", files={"mesh": ("box.stl", box_stl())}, data=data).json()
    assert body["stats"]["engine"] == "pybullet" and body["stats"]["trials"] == 3
    result = body["results"][0]
    assert result["trials"] == 3 and 0 <= result["successes"] <= 3
    assert result["success"] == (result["successes"] >= 2)


@pytest.mark.parametrize(
    ("fields", "says"),
    [
        ({"trials": "3"}, "pose noise"),
        ({"engine": "mujoco", "gripper": "robotiq-2f85"}, "franka"),
        ({"poses": json.dumps([(2 * np.eye(4)).tolist()])}, "not a rigid transform"),
        ({"poses": None}, "poses"),
    ],
)
def test_bad_requests_are_422_saying_what_to_change(client, fields, says) -> None:
    data = {"poses": json.dumps(poses()[:1]), "gripper": "franka", **fields}
    data = {k: v for k, v in data.items() if v is not None}
    response = client.post("/grasps/simulate", files={"mesh": ("box.stl", box_stl())}, data=data)
    assert response.status_code == 422
    assert says in response.json()["detail"]


def test_gtp_simulate_mesh_prints_the_same_answer(client, tmp_path, capsys) -> None:
    mesh, pose_file = tmp_path / "box.stl", tmp_path / "poses.json"
    mesh.write_bytes(box_stl())
    pose_file.write_text(json.dumps(poses()))
    out = tmp_path / "answer.json"
    code = main(["simulate", "--mesh", str(mesh), "--poses", str(pose_file), "--gripper", "franka",
                 "--mass", "0.3", "--mu", "0.5", "--out", str(out)])  # fmt: skip
    assert code == 0
    cli = json.loads(out.read_text())
    data = {"poses": json.dumps(poses()), "gripper": "franka", "mass": "0.3", "friction": "0.5"}
    api = client.post("/grasps/simulate", files={"mesh": ("box.stl", box_stl())}, data=data).json()
    assert cli["results"] == api["results"]
    assert "1 of 2 poses held (mujoco, acronym protocol" in capsys.readouterr().err
