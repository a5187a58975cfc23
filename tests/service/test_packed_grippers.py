"""Packed storage keeps a grasp's own gripper label where it differs from its part's (an import for
another gripper than the part's grasps were planned for)."""

from __future__ import annotations

import io

import h5py
import sample_meshes as sm


def store(client, fmt: str, name: str, gripper: str) -> dict:
    files = {"mesh": (f"m.{fmt}", sm.export(sm.capsule(), fmt))}
    form = {"name": name, "grasps_per_part": "12", "gripper": gripper}
    response = client.post("/parts", files=files, data=form)
    assert response.status_code == 201, response.text
    return response.json()


def grasp_ids(client, stored: dict) -> list[int]:
    return [g["id"] for p in stored["parts"] for g in client.get(f"/parts/{p['id']}").json()["grasps"]]


def import_grasps(client, object_id: int, data: bytes, **form):
    return client.post(f"/objects/{object_id}/grasps", files={"grasps": ("g.h5", data)}, data=form)


def test_grasps_imported_for_another_gripper_keep_their_label(client) -> None:
    stored = store(client, "stl", "capsule", "robotiq-2f85")
    object_id = stored["object"]["id"]
    exported = client.get(f"/objects/{object_id}/grasps?format=acronym").content
    with h5py.File(io.BytesIO(exported), "r") as f:
        n = len(f["grasps/transforms"][()])
    copy = store(client, "ply", "copy", "franka")
    planned = grasp_ids(client, copy)
    response = import_grasps(client, copy["object"]["id"], exported)
    assert response.status_code == 201, response.text
    body = response.json()
    new = [i for i in body["grasp_ids"] if i is not None]
    assert body["stored"] == len(new) > 0 and len(body["grasp_ids"]) == n
    assert {client.get(f"/grasps/{i}").json()["gripper"] for i in new} == {"robotiq-2f85"}
    assert {client.get(f"/grasps/{i}").json()["gripper"] for i in planned} == {"franka"}
    # The same poses for the same gripper are known now.
    again = import_grasps(client, copy["object"]["id"], exported).json()
    assert again["stored"] == 0 and again["existing"] == len(new)
