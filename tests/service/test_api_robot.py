"""Robot-ready grasps over HTTP: grippers, poses checked independently, evaluation, export (docs/api.md).

The collision checks here are tests/gtp/robot_checks.py: trimesh's CollisionManager on freshly built
box meshes plus `contains` on points filling the boxes, not the planner's fcl box objects.
"""

from __future__ import annotations

import io
import json

import h5py
import numpy as np
import pytest
import sample_meshes as sm
import sqlalchemy as sa
import trimesh

from gtp.catalog import demo_catalog
from gtp.gripper import FRANKA, PRESETS, ROBOTIQ_2F85
from service.cli import main
from service.store.packing import pack_block, unpack_block
from tests.gtp.robot_checks import contacts_between_pads, opened_gripper_hits


@pytest.fixture(scope="module")
def catalog() -> dict[str, trimesh.Trimesh]:
    """A reduced demo catalog: the three objects the robot tests store and query."""
    wanted = {"bottle", "screwdriver", "lightbulb"}
    return {o.name: o.mesh for o in demo_catalog() if o.name in wanted}


def ply(mesh: trimesh.Trimesh) -> bytes:
    return sm.export(mesh, "ply")


def assert_executable(mesh: trimesh.Trimesh, grasps: list[dict], gripper=FRANKA) -> None:
    """Every grasp's pose: rigid, collision-free when checked independently, contacts between the pads."""
    assert grasps
    for g in grasps:
        pose, contacts = np.array(g["pose"]), np.array(g["contacts"])
        np.testing.assert_allclose(pose[:3, :3].T @ pose[:3, :3], np.eye(3), atol=1e-9)
        np.testing.assert_allclose(g["approach"], pose[:3, 2], atol=1e-12)
        assert g["collision_free"] is True
        assert 0.0 <= g["robust_quality"] <= 1.0
        assert not opened_gripper_hits(mesh, gripper, pose)
        assert contacts_between_pads(gripper, pose, contacts, atol=1e-7)


def test_grippers_lists_both_presets_with_their_geometry(client) -> None:
    body = client.get("/grippers").json()
    assert body["default"] == "robotiq-2f85"
    by_name = {g["name"]: g for g in body["grippers"]}
    assert set(by_name) == {"franka", "robotiq-2f85"}
    assert by_name["franka"]["max_opening"] == 0.080 and by_name["robotiq-2f85"]["max_opening"] == 0.085
    assert by_name["franka"]["finger_z"] == [0.0585, 0.1122]
    assert by_name["franka"]["centre_depth"] == 0.1034
    fingers = by_name["franka"]["boxes_at_max_opening"][:2]
    assert [f["centre"][0] for f in fingers] == pytest.approx([-(0.04 + 0.0265 / 2), 0.04 + 0.0265 / 2])


BAD_GRIPPERS = [
    ("nope", "unknown gripper"),
    ("{not json", "not valid JSON"),
    (json.dumps({"name": "x", "max_opening": 0.05}), "missing"),
    (json.dumps({**FRANKA.to_dict(), "max_opening": -1}), "max_opening must be positive"),
]


@pytest.mark.parametrize("endpoint", ["/grasps", "/transfer", "/parts", "/grasps/evaluate"])
@pytest.mark.parametrize(("gripper", "says"), BAD_GRIPPERS)
def test_a_bad_gripper_is_422_with_what_to_change(client, capsule_stl, endpoint, gripper, says) -> None:
    data = {"gripper": gripper}
    if endpoint == "/parts":
        data["name"] = "x"
    if endpoint == "/grasps/evaluate":
        data["poses"] = json.dumps([np.eye(4).tolist()])
    response = client.post(endpoint, files={"mesh": ("c.stl", capsule_stl)}, data=data)
    assert response.status_code == 422
    assert response.headers["content-type"].startswith("application/problem+json")
    assert says in response.json()["detail"]
    assert client.get("/health").json()["objects"] == 0


@pytest.mark.parametrize("name", ["bottle", "screwdriver"])
def test_franka_grasps_on_the_catalog_are_executable_checked_independently(client, catalog, name) -> None:
    mesh = catalog[name]
    response = client.post(
        "/grasps", files={"mesh": (f"{name}.ply", ply(mesh))}, data={"n": 8, "gripper": "franka"}
    )
    assert response.status_code == 200
    body = response.json()
    assert len(body["grasps"]) == 8 == body["stats"]["valid"]
    assert (
        body["stats"]["collision_rejected"] >= 0 and body["stats"]["antipodal"] <= body["stats"]["attempted"]
    )
    assert_executable(mesh, body["grasps"])
    quality = [g["quality"] for g in body["grasps"]]
    assert quality == sorted(quality, reverse=True)


def test_franka_transfer_from_robotiq_grasps_is_executable_checked_independently(client, catalog) -> None:
    # Stored for the default robotiq-2f85; the query asks for franka, so every grasp is re-posed for it.
    for name in ("bottle", "screwdriver"):
        stored = client.post(
            "/parts",
            files={"mesh": (f"{name}.ply", ply(catalog[name]))},
            data={"name": name, "grasps_per_part": 6},
        )
        assert stored.status_code == 201
    part_id = stored.json()["parts"][0]["id"]
    assert {g["gripper"] for g in client.get(f"/parts/{part_id}").json()["grasps"]} == {"robotiq-2f85"}
    mesh = catalog["lightbulb"]
    response = client.post(
        "/transfer",
        files={"mesh": ("lightbulb.ply", ply(mesh))},
        data={"gripper": "franka", "max_grasps": 30, "rank_by": "robust_quality"},
    )
    assert response.status_code == 200
    body = response.json()
    grasps = body["grasps"]
    assert_executable(mesh, grasps)
    assert body["stats"]["collision_rejected"] >= 0 and body["stats"]["jaw_rejected"] >= 0
    assert all(np.linalg.norm(np.subtract(*g["contacts"])) <= FRANKA.max_opening + 1e-9 for g in grasps)
    robust = [g["robust_quality"] for g in grasps]
    assert robust == sorted(robust, reverse=True)
    carried = [g for g in grasps if g["origin"] != "planned"]
    assert all(g["fidelity"] is not None and g["source_grasp_id"] is not None for g in carried)


def test_gripper_width_overrides_the_preset_opening(client) -> None:
    mesh = sm.box((0.02, 0.05, 0.06))
    response = client.post(
        "/grasps",
        files={"mesh": ("b.ply", ply(mesh))},
        data={"n": 6, "gripper": "franka", "gripper_width": 0.03},
    )
    assert response.status_code == 200
    grasps = response.json()["grasps"]
    narrow = FRANKA.with_opening(0.03)
    assert_executable(mesh, grasps, narrow)
    assert all(g["width"] <= 0.03 for g in grasps)


def test_default_gripper_is_the_robotiq_with_its_085_opening(client) -> None:
    mesh = sm.capsule()
    body = client.post("/grasps", files={"mesh": ("c.ply", ply(mesh))}, data={"n": 6}).json()
    assert_executable(mesh, body["grasps"], ROBOTIQ_2F85)


def test_evaluate_scores_planner_poses_back_as_valid_and_empty_space_as_nothing(client, catalog) -> None:
    mesh = catalog["screwdriver"]
    files = {"mesh": ("s.ply", ply(mesh))}
    planned = client.post("/grasps", files=files, data={"n": 6, "gripper": "franka"}).json()["grasps"]
    far = np.eye(4)
    far[:3, 3] = [1.0, 1.0, 1.0]
    poses = [g["pose"] for g in planned] + [far.tolist()]
    for how in ("field", "file"):
        payload = json.dumps(poses)
        if how == "field":
            response = client.post(
                "/grasps/evaluate", files=files, data={"poses": payload, "gripper": "franka"}
            )
        else:
            response = client.post(
                "/grasps/evaluate",
                files={**files, "poses": ("poses.json", payload.encode())},
                data={"gripper": "franka"},
            )
        assert response.status_code == 200, how
        scored = response.json()["grasps"]
        assert len(scored) == len(poses)
        for g, s in zip(planned, scored[:-1], strict=True):
            assert s["valid"] and s["collision_free"]
            np.testing.assert_allclose(s["contacts"], g["contacts"], atol=1e-6)
            assert s["quality"] == pytest.approx(g["quality"], abs=1e-9)
            assert s["width"] == pytest.approx(g["width"], abs=1e-6)
        empty = scored[-1]
        assert empty["contacts"] is None and empty["valid"] is False and empty["width"] == 0
        assert empty["pose"] == far.tolist()


@pytest.mark.parametrize(
    ("poses", "says"),
    [
        ([np.eye(4).tolist(), (2 * np.eye(4)).tolist()], "pose 1 is not a rigid transform"),
        ([np.eye(4).tolist(), [[1, 0, 0], [0, 1, 0], [0, 0, 1]]], "pose 1 is not a 4x4"),
        ([], "non-empty"),
        ("[[[1,", "not valid JSON"),
    ],
)
def test_evaluate_refuses_bad_poses_naming_the_index(client, capsule_stl, poses, says) -> None:
    payload = poses if isinstance(poses, str) else json.dumps(poses)
    response = client.post(
        "/grasps/evaluate", files={"mesh": ("c.stl", capsule_stl)}, data={"poses": payload}
    )
    assert response.status_code == 422
    assert says in response.json()["detail"]


def test_export_json_and_acronym_hold_the_stored_poses(
    client, database_url, monkeypatch, tmp_path, capsys
) -> None:
    monkeypatch.setenv("GTP_DATABASE_URL", database_url)
    stored = client.post(
        "/parts",
        files={"mesh": ("c.stl", sm.export(sm.dumbbell(), "stl"))},
        data={"name": "dumbbell", "grasps_per_part": 3, "gripper": "franka"},
    ).json()
    object_id = stored["object"]["id"]
    kept = {g["id"]: g for p in stored["parts"] for g in client.get(f"/parts/{p['id']}").json()["grasps"]}
    assert kept and all(g["pose"] is not None and g["gripper"] == "franka" for g in kept.values())

    body = client.get(f"/objects/{object_id}/grasps", params={"format": "json"}).json()
    assert body["object"]["name"] == "dumbbell"
    assert {g["id"] for g in body["grasps"]} == set(kept)
    for g in body["grasps"]:
        assert g["pose"] == kept[g["id"]]["pose"] and g["robust_quality"] == kept[g["id"]]["robust_quality"]
        assert g["part_id"] in {p["id"] for p in stored["parts"]}

    response = client.get(f"/objects/{object_id}/grasps", params={"format": "acronym"})
    assert response.status_code == 200 and response.headers["content-type"] == "application/x-hdf5"
    with h5py.File(io.BytesIO(response.content), "r") as f:
        ids = f["grasps/ids"][()]
        np.testing.assert_array_equal(f["grasps/transforms"][()], [kept[i]["pose"] for i in ids])
        np.testing.assert_array_equal(
            f["grasps/qualities/gtp/robust_quality"][()], [kept[i]["robust_quality"] for i in ids]
        )
        assert f["grasps/transforms"].shape == (len(kept), 4, 4)
        assert f["grasps/part_ids"].shape == (len(kept),)
        assert f["object/file"][()].decode() == "dumbbell.stl" and f["object/scale"][()] == 1.0
        assert "flex" not in f["grasps/qualities"]  # no outcomes are stored: no success labels invented

    out = tmp_path / "d.h5"
    assert main(["export", str(object_id), "--format", "acronym", "--out", str(out)]) == 0
    with h5py.File(out, "r") as f:
        np.testing.assert_array_equal(f["grasps/ids"][()], ids)
    capsys.readouterr()
    assert main(["export", str(object_id)]) == 0
    assert json.loads(capsys.readouterr().out)["grasps"] == body["grasps"]


def test_grasps_stored_before_v2_are_exported_without_a_pose(client, database_url) -> None:
    stored = client.post(
        "/parts",
        files={"mesh": ("c.stl", sm.export(sm.capsule(), "stl"))},
        data={"name": "c", "grasps_per_part": 3},
    ).json()
    engine = sa.create_engine(database_url)
    with engine.begin() as connection:
        # The part of the first grasp as stored before v2: no pose, robust quality, clearance or gripper.
        old, part_id = connection.execute(
            sa.text("SELECT first_grasp_id, part_id FROM grasp_blocks ORDER BY first_grasp_id LIMIT 1")
        ).one()
        rows = connection.execute(
            sa.text("SELECT first_grasp_id, data FROM grasp_blocks WHERE part_id = :p"), {"p": part_id}
        ).all()
        for first, data in rows:
            records = unpack_block(data)
            records["pose"], records["robust_quality"], records["clearance"] = np.nan, np.nan, np.nan
            connection.execute(
                sa.text("UPDATE grasp_blocks SET data = :d WHERE first_grasp_id = :i"),
                {"d": pack_block(records, None, 16), "i": first},
            )
        n_old = sum(len(unpack_block(data)) for _, data in rows)
        connection.execute(sa.text("UPDATE parts SET gripper = NULL WHERE id = :p"), {"p": part_id})
    engine.dispose()
    object_id = stored["object"]["id"]
    body = client.get(f"/objects/{object_id}/grasps").json()
    by_id = {g["id"]: g for g in body["grasps"]}
    assert by_id[old]["pose"] is None and by_id[old]["gripper"] is None
    with h5py.File(io.BytesIO(client.get(f"/objects/{object_id}/grasps?format=acronym").content), "r") as f:
        assert old not in f["grasps/ids"][()] and f.attrs["skipped_without_pose"] == n_old
    for fmt in ("graspnet", "moveit"):
        response = client.get(f"/objects/{object_id}/grasps", params={"format": fmt})
        assert response.headers["X-Skipped-Without-Pose"] == str(n_old)
    rows = np.load(io.BytesIO(client.get(f"/objects/{object_id}/grasps?format=graspnet").content))
    assert len(rows) == len(body["grasps"]) - n_old
    # A stored grasp without a pose still transfers: it is posed on the query.
    response = client.post("/transfer", files={"mesh": ("q.stl", sm.export(sm.capsule(), "stl"))})
    assert response.status_code == 200 and all(g["pose"] is not None for g in response.json()["grasps"])


def test_export_of_an_unknown_object_or_format(client) -> None:
    assert client.get("/objects/999/grasps").status_code == 404
    assert client.get("/objects/999/grasps", params={"format": "obj"}).status_code == 422


def test_a_custom_gripper_is_stored_as_its_json(client) -> None:
    custom = {**ROBOTIQ_2F85.to_dict(), "name": "long-fingers", "finger_z": [0.1, 0.2], "centre_depth": 0.15}
    stored = client.post(
        "/parts",
        files={"mesh": ("c.stl", sm.export(sm.capsule(), "stl"))},
        data={"name": "c", "grasps_per_part": 2, "gripper": json.dumps(custom)},
    ).json()
    grasps = client.get(f"/parts/{stored['parts'][0]['id']}").json()["grasps"]
    assert grasps and all(g["gripper"] == custom for g in grasps)
    assert set(PRESETS) == {"franka", "robotiq-2f85"}
