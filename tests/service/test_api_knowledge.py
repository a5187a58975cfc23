"""Grasp knowledge over HTTP (docs/api.md): outcomes, success estimates, tags, imported labelled grasps, and
what transfer carries of them; on the test database (SQLite or Postgres)."""

from __future__ import annotations

import io
import json
import re

import h5py
import numpy as np
import pytest
import sample_meshes as sm
import sqlalchemy as sa

from gtp.knowledge import success_estimate
from service.store import repositories

FLEX = "grasps/qualities/flex/object_in_gripper"


def store(client, mesh=None, name="capsule", fmt="stl", category="handle", grasps_per_part=12) -> dict:
    data = sm.export(mesh if mesh is not None else sm.capsule(), fmt)
    response = client.post(
        "/parts",
        files={"mesh": (f"m.{fmt}", data)},
        data={"name": name, "category": category, "grasps_per_part": str(grasps_per_part)},
    )
    assert response.status_code == 201, response.text
    return response.json()


def grasp_ids(client, stored: dict) -> list[int]:
    return [g["id"] for p in stored["parts"] for g in client.get(f"/parts/{p['id']}").json()["grasps"]]


def post_outcome(client, grasp_id: int, success: bool, source: str = "robot"):
    return client.post(f"/grasps/{grasp_id}/outcomes", json={"success": success, "source": source})


def h5_with(poses: np.ndarray, labels: np.ndarray | None = None) -> bytes:
    buffer = io.BytesIO()
    with h5py.File(buffer, "w") as f:
        f["grasps/transforms"] = poses
        if labels is not None:
            f[FLEX] = labels
    return buffer.getvalue()


def import_grasps(client, object_id: int, data: bytes, filename: str = "g.h5", **form):
    return client.post(f"/objects/{object_id}/grasps", files={"grasps": (filename, data)}, data=form)


# ---- outcomes and the success estimate ----------------------------------------------------------
def test_outcomes_are_counted_and_move_the_success_estimate(client) -> None:
    gid = grasp_ids(client, store(client))[0]
    before = client.get(f"/grasps/{gid}").json()
    assert before["outcomes"] == {"trials": 0, "successes": 0}
    assert before["success_estimate"] == pytest.approx(min(max(before["robust_quality"], 0.01), 0.99))
    assert before["pose"] is not None and before["tags"] == []
    for success in (True, False, False):
        response = post_outcome(client, gid, success)
        assert response.status_code == 201
    after = response.json()
    assert after["outcomes"] == {"trials": 3, "successes": 1}
    assert after["success_estimate"] == pytest.approx(float(success_estimate(3, 1, before["robust_quality"])))
    assert client.get(f"/grasps/{gid}").json()["outcomes"] == {"trials": 3, "successes": 1}


@pytest.mark.parametrize(
    "body", [{"success": "yes", "source": "robot"}, {"success": True}, {"success": True, "source": ""}]
)
def test_a_bad_outcome_is_422(client, body) -> None:
    gid = grasp_ids(client, store(client))[0]
    assert client.post(f"/grasps/{gid}/outcomes", json=body).status_code == 422


def test_outcomes_and_tags_of_a_missing_grasp_are_404(client) -> None:
    assert client.get("/grasps/999999").status_code == 404
    assert post_outcome(client, 999999, True).status_code == 404
    assert client.put("/grasps/999999/tags", json={"tags": ["x"]}).status_code == 404
    assert client.put("/parts/999999/tags", json={"tags": ["x"]}).status_code == 404


def test_knowledge_writes_need_the_key(make_client) -> None:
    client = make_client(api_key="secret")
    assert post_outcome(client, 1, True).status_code == 401
    assert client.put("/parts/1/tags", json={"tags": ["x"]}).status_code == 401
    assert client.post("/grasps/1/tags", json={"tags": ["x"]}).status_code == 401
    assert import_grasps(client, 1, b"[]").status_code == 401
    assert client.get("/grasps/1").status_code == 404


def test_repository_adds_outcomes_in_bulk_and_counts_them(client) -> None:
    ids = grasp_ids(client, store(client))[:3]
    db = client.app.state.service.db
    with db.write() as session:
        added = repositories.add_outcomes(
            session, [ids[0], ids[0], ids[1]], [True, False, True], "simulation"
        )
    assert added == 3
    with db.read() as session:
        counts = repositories.outcome_counts(session, ids)
    assert counts == {ids[0]: (2, 1), ids[1]: (1, 1)}
    with db.write() as session, pytest.raises(ValueError, match="one per grasp"):
        repositories.add_outcomes(session, ids, [True], "simulation")


def test_deleting_the_object_removes_its_outcomes_and_tags(client, clean_database) -> None:
    stored = store(client)
    gid = grasp_ids(client, stored)[0]
    post_outcome(client, gid, True)
    client.put(f"/grasps/{gid}/tags", json={"tags": ["pour"]})
    client.put(f"/parts/{stored['parts'][0]['id']}/tags", json={"tags": ["handle"]})
    assert client.delete(f"/objects/{stored['object']['id']}").status_code == 204
    engine = sa.create_engine(clean_database)
    with engine.connect() as connection:
        for table in ("outcomes", "grasp_tags", "part_tags"):
            assert connection.execute(sa.text(f"SELECT count(*) FROM {table}")).scalar() == 0
    engine.dispose()


# ---- tags ---------------------------------------------------------------------------------------
def test_put_sets_tags_post_adds_them_and_both_show_on_part_and_grasp(client) -> None:
    stored = store(client)
    part_id = stored["parts"][0]["id"]
    gid = grasp_ids(client, stored)[0]
    assert client.put(f"/parts/{part_id}/tags", json={"tags": ["Handle ", "grip"]}).json() == {
        "tags": ["grip", "handle"]
    }
    assert client.post(f"/parts/{part_id}/tags", json={"tags": ["pour", "handle"]}).json()["tags"] == [
        "grip", "handle", "pour",
    ]  # fmt: skip
    assert client.put(f"/parts/{part_id}/tags", json={"tags": ["pour"]}).json()["tags"] == ["pour"]
    client.post(f"/grasps/{gid}/tags", json={"tags": ["lift"]})
    part = client.get(f"/parts/{part_id}").json()
    assert part["tags"] == ["pour"]
    assert next(g for g in part["grasps"] if g["id"] == gid)["tags"] == ["lift"]
    assert client.get(f"/grasps/{gid}").json()["tags"] == ["lift"]
    assert client.put(f"/grasps/{gid}/tags", json={"tags": []}).json()["tags"] == []


@pytest.mark.parametrize("tags", [[""], ["x" * 51], [3], ["a\x00b"], [f"t{i}" for i in range(33)]])
def test_bad_tags_are_422(client, tags) -> None:
    part_id = store(client)["parts"][0]["id"]
    assert client.put(f"/parts/{part_id}/tags", json={"tags": tags}).status_code == 422


# ---- import of labelled grasps ------------------------------------------------------------------
def test_an_exported_acronym_file_imports_back_with_identical_poses(client) -> None:
    stored = store(client)
    object_id = stored["object"]["id"]
    exported = client.get(f"/objects/{object_id}/grasps?format=acronym").content
    with h5py.File(io.BytesIO(exported), "r") as f:
        poses, ids = f["grasps/transforms"][()], f["grasps/ids"][()].tolist()
    # Into the same object: every pose is one of its stored grasps; nothing is stored twice.
    body = import_grasps(client, object_id, exported).json()
    assert body["grasp_ids"] == ids and body["stored"] == 0 and body["existing"] == len(ids)
    # Into a copy (the same mesh sent as PLY: other bytes, other object): stored anew, identical poses.
    copy = store(client, fmt="ply", name="copy", grasps_per_part=0)["object"]["id"]
    response = import_grasps(client, copy, exported)
    assert response.status_code == 201
    body = response.json()
    assert body["stored"] == len(ids) and body["refused"] == [] and body["outcomes"] == 0
    for new_id, pose in zip(body["grasp_ids"], poses, strict=True):
        grasp = client.get(f"/grasps/{new_id}").json()
        assert grasp["object_id"] == copy and grasp["gripper"] == "robotiq-2f85"
        np.testing.assert_array_equal(grasp["pose"], pose)
    exported_copy = client.get(f"/objects/{copy}/grasps?format=acronym").content
    with h5py.File(io.BytesIO(exported_copy), "r") as f:
        np.testing.assert_array_equal(np.sort(f["grasps/transforms"][()], axis=0), np.sort(poses, axis=0))
    n_grasps = sum(p["n_grasps"] for p in client.get(f"/objects/{copy}").json()["parts"])
    assert n_grasps == len(ids)


def test_flex_labels_become_outcomes_of_the_imported_grasps(client) -> None:
    object_id = store(client)["object"]["id"]
    exported = client.get(f"/objects/{object_id}/grasps?format=acronym").content
    with h5py.File(io.BytesIO(exported), "r") as f:
        poses = f["grasps/transforms"][()]
    labels = (np.arange(len(poses)) % 3 == 0).astype(np.float64)
    copy = store(client, fmt="ply", name="copy", grasps_per_part=0)["object"]["id"]
    body = import_grasps(client, copy, h5_with(poses, labels), source="acronym-flex").json()
    assert body["outcomes"] == len(poses)
    for new_id, label in zip(body["grasp_ids"], labels, strict=True):
        assert client.get(f"/grasps/{new_id}").json()["outcomes"] == {"trials": 1, "successes": int(label)}
    # Labels for grasps already stored are recorded on them.
    again = import_grasps(client, copy, h5_with(poses, labels)).json()
    assert again["grasp_ids"] == body["grasp_ids"] and again["stored"] == 0
    assert client.get(f"/grasps/{body['grasp_ids'][0]}").json()["outcomes"] == {"trials": 2, "successes": 2}


def test_json_import_stores_the_good_poses_and_says_why_the_others_are_refused(client) -> None:
    stored = store(client)
    object_id = stored["object"]["id"]
    good = client.get(f"/grasps/{grasp_ids(client, stored)[0]}").json()["pose"]
    copy = store(client, fmt="ply", name="copy", grasps_per_part=0)["object"]["id"]
    far = np.eye(4)
    far[:3, 3] = [1.0, 1.0, 1.0]
    items = [
        {"pose": good, "success": True},
        {"pose": far.tolist()},
        {"pose": np.eye(4).tolist(), "success": False},  # the palm inside the capsule
        {"pose": (2 * np.eye(4)).tolist()},
    ]
    response = import_grasps(client, copy, json.dumps(items).encode(), "g.json")
    assert response.status_code == 201
    body = response.json()
    assert body["grasp_ids"][0] is not None and body["grasp_ids"][1:] == [None, None, None]
    reasons = {r["index"]: r["reason"] for r in body["refused"]}
    assert "meet nothing" in reasons[1]
    assert "collides" in reasons[2]
    assert "rigid" in reasons[3]
    assert body["stored"] == 1 and body["outcomes"] == 1
    assert object_id != copy


@pytest.mark.parametrize(
    ("data", "says"),
    [
        (b"\x89HDF\r\n\x1a\nnot really", "cannot be read"),
        (h5_with(np.zeros((2, 3, 3))), "(N, 4, 4)"),
        (h5_with(np.tile(np.eye(4), (2, 1, 1)), np.array([0.5, 1.0])), "0 or 1"),
        (b"{not json", "neither an HDF5 file nor valid JSON"),
        (b"[]", "non-empty"),
        (json.dumps([{"pose": [[1, 2]]}]).encode(), "grasp 0"),
        (json.dumps([{"pose": np.eye(4).tolist(), "success": 1}]).encode(), "success"),
    ],
)
def test_an_unreadable_grasps_file_is_422(client, data, says) -> None:
    object_id = store(client, grasps_per_part=0)["object"]["id"]
    response = import_grasps(client, object_id, data)
    assert response.status_code == 422
    assert says in response.json()["detail"]


def test_import_onto_a_missing_object_is_404_and_onto_one_without_its_mesh_409(
    client, clean_database
) -> None:
    assert import_grasps(client, 999999, h5_with(np.eye(4)[None])).status_code == 404
    object_id = store(client, grasps_per_part=0)["object"]["id"]
    engine = sa.create_engine(clean_database)
    with engine.begin() as connection:
        connection.execute(sa.text("UPDATE objects SET mesh = NULL"))
    engine.dispose()
    response = import_grasps(client, object_id, h5_with(np.eye(4)[None]))
    assert response.status_code == 409
    assert "POST /parts" in response.json()["detail"]


# ---- transfer carries knowledge -----------------------------------------------------------------
QUERY = sm.export(sm.capsule(height=0.11, radius=0.021), "stl")


def transfer(client, **form) -> dict:
    response = client.post(
        "/transfer",
        files={"mesh": ("q.stl", QUERY)},
        data={"max_grasps": "12", **{k: str(v) for k, v in form.items()}},
    )
    assert response.status_code == 200, response.text
    return response.json()


def test_transfer_reports_source_knowledge_and_ranks_by_quality_without_outcomes(client) -> None:
    store(client)
    body = transfer(client)
    assert body["stats"]["rank_by"] == "quality"
    quality = [g["quality"] for g in body["grasps"]]
    assert quality == sorted(quality, reverse=True)
    carried = [g for g in body["grasps"] if g["origin"] != "planned"]
    assert carried
    for g in carried:
        assert g["source_outcomes"] == {"trials": 0, "successes": 0}
        assert g["source_category"] == "handle"
        assert g["predicted_success"] == pytest.approx(min(max(g["robust_quality"], 0.01), 0.99))
    for g in body["grasps"]:
        if g["origin"] == "planned":
            assert g["source_outcomes"] is None and g["source_category"] is None and g["tags"] == []
    assert body["stats"]["source_categories"] == {"handle": len(carried)}


def test_outcomes_make_predicted_success_the_default_order(client) -> None:
    store(client)
    first = transfer(client)
    faithful = [g for g in first["grasps"] if g["origin"] == "transferred"]
    failing = faithful[0]["source_grasp_id"]
    for _ in range(6):
        post_outcome(client, failing, False)
    body = transfer(client)
    assert body["stats"]["rank_by"] == "predicted_success"
    predicted = [g["predicted_success"] for g in body["grasps"]]
    assert predicted == sorted(predicted, reverse=True)
    tried = [g for g in body["grasps"] if g["source_grasp_id"] == failing]
    for g in tried:
        assert g["source_outcomes"] == {"trials": 6, "successes": 0}
        assert g["predicted_success"] < g["robust_quality"] or g["origin"] == "adapted"
    by_quality = transfer(client, rank_by="quality")
    assert by_quality["stats"]["rank_by"] == "quality"


def test_tags_carry_through_transfer_and_task_keeps_only_tagged_grasps(client) -> None:
    stored = store(client)
    part_id = stored["parts"][0]["id"]
    gid = transfer(client)["grasps"][0]["source_grasp_id"] or grasp_ids(client, stored)[0]
    client.put(f"/parts/{part_id}/tags", json={"tags": ["handle"]})
    client.put(f"/grasps/{gid}/tags", json={"tags": ["pour"]})
    body = transfer(client)
    for g in body["grasps"]:
        if g["origin"] == "transferred":
            assert "handle" in g["tags"]
            assert ("pour" in g["tags"]) == (g["source_grasp_id"] == gid)
    poured = transfer(client, task="pour")
    assert poured["stats"]["planned"] == 0
    assert all(g["source_grasp_id"] == gid and "pour" in g["tags"] for g in poured["grasps"])
    assert transfer(client, task="nothing-has-this")["grasps"] == []


def test_a_task_that_leaves_the_answer_short_says_why(client) -> None:
    stored = store(client)
    for part in stored["parts"]:
        client.put(f"/parts/{part['id']}/tags", json={"tags": ["handle"]})
    assert transfer(client, max_grasps=100)["warnings"] == []
    body = transfer(client, task="handle", max_grasps=100)
    n = len(body["grasps"])
    assert 0 < n < 20 and body["stats"]["planned"] == 0
    (warning,) = body["warnings"]
    landed = int(re.search(r"(\d+) such grasps landed", warning).group(1))  # type: ignore[union-attr]
    assert f"task 'handle': {n} grasps, fewer than the 20" in warning and "none is planned" in warning
    assert landed >= n and f"{n} of them have a collision-free pose for robotiq-2f85" in warning
    nothing = transfer(client, task="nothing-has-this", max_grasps=100)
    assert nothing["grasps"] == [] and "nothing stored tagged 'nothing-has-this'" in nothing["warnings"][0]
    assert transfer(client, task="handle", max_grasps=n)["warnings"] == []  # as many as asked for


def test_a_source_part_tagged_avoid_gives_no_grasps(client) -> None:
    stored = store(client)
    for part in stored["parts"]:
        client.post(f"/parts/{part['id']}/tags", json={"tags": ["avoid"]})
    body = transfer(client)
    assert body["grasps"] and all(g["origin"] == "planned" for g in body["grasps"])
    assert body["stats"]["attempted"] == 0
    assert "avoid" in body["parts"][0]["matches"][0]["note"]


@pytest.mark.xfail(
    strict=True,
    reason="with the real 2F-85 model no mug-handle grasp carried onto the screwdriver's handle finds a "
    "collision-free pose whose pads land on it (8 grasps a part stored); transfer retrieval is open work",
)
def test_the_demo_catalog_comes_tagged_with_its_part_names_and_task_picks_them(make_client) -> None:
    from gtp.catalog import screwdriver
    from service.app.usecases import load_demo

    client = make_client(grasps_per_part=8)
    stored = {s.row.name: s.row.id for s in load_demo(client.app.state.service)}
    tags = {}
    for name, object_id in stored.items():
        parts = client.get(f"/objects/{object_id}").json()["parts"]
        tags[name] = {t for p in parts for t in client.get(f"/parts/{p['id']}").json()["tags"]}
    assert {"handle", "shank"} <= tags["screwdriver"] and "handle" in tags["mug"] and "neck" in tags["bottle"]
    files = {"mesh": ("query.stl", sm.export(screwdriver().mesh, "stl"))}
    # Every stored part matched (top_k 20): the task, not the ranking, decides which grasps come back.
    query = {"exclude_object_id": str(stored["screwdriver"]), "task": "handle", "top_k": "20"}
    body = client.post("/transfer", files=files, data=query).json()
    assert body["grasps"] and all("handle" in g["tags"] for g in body["grasps"])
    assert {g["source_category"] for g in body["grasps"]} <= {"mug"}  # the only other handle in the catalog


def test_gtp_demo_tags_an_untagged_stored_demo_object_but_keeps_tags_a_user_set(make_client) -> None:
    from service.app.usecases import load_demo

    client = make_client(grasps_per_part=4)
    service = client.app.state.service
    stored = {s.row.name: s.row.id for s in load_demo(service)}

    def part_tags(name: str) -> list[list[str]]:
        parts = client.get(f"/objects/{stored[name]}").json()["parts"]
        return [client.get(f"/parts/{p['id']}").json()["tags"] for p in parts]

    def set_tags(name: str, tags: list[list[str]]) -> None:
        parts = client.get(f"/objects/{stored[name]}").json()["parts"]
        for part, these in zip(parts, tags, strict=True):
            assert client.put(f"/parts/{part['id']}/tags", json={"tags": these}).status_code == 200

    tagged = part_tags("screwdriver")
    set_tags("screwdriver", [[] for _ in tagged])  # as stored before the demo was tagged
    mine = [["pour"]] + [[] for _ in part_tags("mug")[1:]]
    set_tags("mug", mine)
    assert not any(s.created for s in load_demo(service))  # nothing stored again
    assert part_tags("screwdriver") == tagged  # the untagged demo object got its tags back
    assert part_tags("mug") == mine  # the user's tags stand


def test_the_stored_trials_teach_the_prior_of_predicted_success(make_client) -> None:
    """With GTP_PRIOR=learned (the default), once 50 stored grasps on 2 objects have outcomes, a transfer's
    predictions start from what those trials taught: here that every grasp failed."""
    learned = make_client()
    query = {"mesh": ("q.stl", sm.export(sm.capsule(), "stl"))}
    stored = [
        store(learned, grasps_per_part=16),
        store(learned, sm.dumbbell(), "dumbbell", grasps_per_part=16),
    ]
    before = learned.post("/transfer", files=query).json()
    assert before["stats"]["prior"] == "robust_quality"  # no trial yet: nothing to learn from
    form = {"n": "10", "rank_by": "predicted_success"}
    planned = learned.post("/grasps", files=query, data=form).json()
    assert planned["stats"]["prior"] == "robust_quality" and len(planned["grasps"]) == 10
    assert [g["predicted_success"] for g in planned["grasps"]] == [
        min(max(g["robust_quality"], 0.01), 0.99) for g in planned["grasps"]
    ]
    ids = [g for s in stored for g in grasp_ids(learned, s)]
    assert len(ids) >= 50
    for g in ids:
        assert post_outcome(learned, g, False).status_code == 201
    after = learned.post("/transfer", files=query).json()
    plain = make_client(prior="robust_quality").post("/transfer", files=query).json()
    assert after["stats"]["prior"] == "learned" and plain["stats"]["prior"] == "robust_quality"
    # The same grasps, each with one failed trial of its source; the learned model's rating alone counts
    # (it learnt from those trials), against robust quality updated by that trial.
    learned_by_pose = {json.dumps(g["pose"]): g["predicted_success"] for g in after["grasps"]}
    plain_by_pose = {json.dumps(g["pose"]): g["predicted_success"] for g in plain["grasps"]}
    shared = learned_by_pose.keys() & plain_by_pose.keys()
    assert len(shared) >= 10
    assert all(learned_by_pose[p] < 0.2 < plain_by_pose[p] for p in shared)
    # Direct planning rated by the same model: 10 of 20 planned grasps, best predicted first.
    rated = learned.post("/grasps", files=query, data=form).json()
    predicted = [g["predicted_success"] for g in rated["grasps"]]
    assert rated["stats"]["prior"] == "learned" and len(predicted) == 10
    assert predicted == sorted(predicted, reverse=True) and max(predicted) < 0.2
    unrated = learned.post("/grasps", files=query, data={"n": "10"}).json()
    assert unrated["grasps"][0]["predicted_success"] is None and unrated["stats"]["prior"] is None


def test_with_the_learned_model_transfer_pools_carried_and_planned_grasps(make_client) -> None:
    """Ranked by predicted success under the learned model, a transfer returns the best of its carried
    grasps and grasps planned on the whole query, all rated by the model: each of its grasps is rated at
    least as high as the same rank of an answer from the carried grasps alone."""
    client = make_client()
    query = {"mesh": ("q.stl", sm.export(sm.capsule(), "stl"))}
    stored = [
        store(client, grasps_per_part=16),
        store(client, sm.dumbbell(), "dumbbell", grasps_per_part=16),
    ]
    for n, g in enumerate(g for s in stored for g in grasp_ids(client, s)):
        assert post_outcome(client, g, n % 3 != 0).status_code == 201
    form = {"max_grasps": "12"}
    pooled = client.post("/transfer", files=query, data=form).json()
    assert pooled["stats"]["prior"] == "learned" and pooled["stats"]["rank_by"] == "predicted_success"
    assert pooled["stats"]["pooled"] is True and len(pooled["grasps"]) == 12
    predicted = [g["predicted_success"] for g in pooled["grasps"]]
    assert predicted == sorted(predicted, reverse=True)
    carried = client.post("/transfer", files=query, data={**form, "rank_by": "quality"}).json()
    assert carried["stats"]["pooled"] is False and len(carried["grasps"]) == 12
    alone = sorted((g["predicted_success"] for g in carried["grasps"]), reverse=True)
    assert all(p >= a - 1e-12 for p, a in zip(predicted, alone, strict=True))
    # Here the model rates some planned grasps above carried ones; each holds one query part.
    assert any(g["origin"] == "planned" for g in pooled["grasps"])
    assert pooled["stats"]["planned"] == sum(g["origin"] == "planned" for g in pooled["grasps"])
    assert all(0 <= g["query_part"] < len(pooled["parts"]) for g in pooled["grasps"])
    # Fewer asked for is the start of more asked for.
    fewer = client.post("/transfer", files=query, data={"max_grasps": "5"}).json()
    assert [g["pose"] for g in fewer["grasps"]] == [g["pose"] for g in pooled["grasps"][:5]]
    plain = make_client(prior="robust_quality").post("/transfer", files=query, data=form).json()
    assert plain["stats"]["pooled"] is False and plain["stats"]["prior"] == "robust_quality"
