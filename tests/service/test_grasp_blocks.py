"""Grasps stored in blocks (grasp_blocks, service.store.packing.pack_block): every record comes back bit
for bit, a grasp id is never handed out twice (not after a delete, not across migration 0007), and a
deleted object takes its grasps' outcomes and tags with it."""

from __future__ import annotations

import numpy as np
import pytest
import sample_meshes as sm
import sqlalchemy as sa
from alembic import command

from gtp import tol
from gtp.poses import poses_from_contacts, roll_angles
from service.settings import Settings
from service.store.db import make_engine
from service.store.migrate import alembic_config, upgrade
from service.store.packing import GRASP_RECORD, pack_block, pack_grasps, unpack_block
from service.usecases import Service, store_upload


def _records(k: int, seed: int = 0) -> np.ndarray:
    """k records: most posed by the planner's roll search, a few with a pose of their own, one without."""
    rng = np.random.default_rng(seed)
    contacts = rng.normal(scale=0.05, size=(k, 2, 3))
    rolls = rng.integers(0, tol.ROLLS, size=k)
    pose = poses_from_contacts(contacts, 0.1034, roll_angles(tol.ROLLS))[np.arange(k), rolls]
    pose[1] = np.eye(4)  # an imported pose no roll reproduces
    pose[2, :3, 3] += 1e-7  # a planned pose nudged: kept as it is, not snapped to its roll
    normals = rng.normal(size=(k, 2, 3))
    records = pack_grasps(contacts, normals, rng.integers(0, 9000, (k, 2)), rng.uniform(size=k), pose,
                          rng.uniform(size=k), rng.uniform(0, 0.01, size=k))  # fmt: skip
    records["pose"][3] = np.nan  # stored before v2
    records["robust_quality"][3] = np.nan
    return records


@pytest.mark.parametrize("centre_depth", [0.1034, None])
def test_a_block_gives_back_every_record_bit_for_bit(centre_depth: float | None) -> None:
    records = _records(64)
    back = unpack_block(pack_block(records, centre_depth, tol.ROLLS))
    assert back.dtype == GRASP_RECORD and back.tobytes() == records.tobytes()
    quick = unpack_block(pack_block(records, centre_depth, tol.ROLLS), poses=False)
    assert np.isnan(quick["pose"]).all() and np.array_equal(quick["contacts"], records["contacts"])


def test_a_planned_pose_is_stored_as_its_roll_and_takes_far_fewer_bytes() -> None:
    records = _records(64)
    rolled = len(pack_block(records, 0.1034, tol.ROLLS))
    kept = len(pack_block(records, None, tol.ROLLS))
    assert rolled < kept - 40 * 60  # 60 of the 64 poses shrink from 48 bytes to 1
    assert len(unpack_block(pack_block(records[:0], 0.1034, tol.ROLLS))) == 0


def test_a_damaged_block_is_refused() -> None:
    value = pack_block(_records(8), 0.1034, tol.ROLLS)
    with pytest.raises(ValueError, match="not a block"):
        unpack_block(b"xx" + value[2:])
    with pytest.raises(ValueError, match="version"):
        unpack_block(value[:2] + bytes([9]) + value[3:])


def _store(url: str, *meshes: tuple[str, object]) -> list[int]:
    """The ids of the objects stored from the meshes (4 grasps per part)."""
    service = Service.from_settings(Settings(database_url=url, grasps_per_part=4))
    try:
        return [
            store_upload(service, sm.export(mesh, "stl"), "stl", name=name, category=None,
                         grasps_per_part=4, mu=0.5)[0].row.id
            for name, mesh in meshes
        ]  # fmt: skip
    finally:
        service.close()


def _grasp_ids(client, object_id: int) -> list[int]:
    return [g["id"] for g in client.get(f"/objects/{object_id}/grasps").json()["grasps"]]


def test_deleting_an_object_takes_its_outcomes_and_tags_and_its_ids_are_never_reused(
    client, clean_database
) -> None:
    files = {"mesh": ("c.stl", sm.export(sm.capsule(), "stl"))}
    first = client.post("/parts", files=files, data={"name": "c", "grasps_per_part": 4}).json()["object"]
    old = _grasp_ids(client, first["id"])
    assert old and old == sorted(old) and len(set(old)) == len(old)
    trial = {"success": True, "source": "robot"}
    assert client.post(f"/grasps/{old[0]}/outcomes", json=trial).status_code == 201
    assert client.put(f"/grasps/{old[0]}/tags", json={"tags": ["pour"]}).status_code == 200
    assert client.get(f"/grasps/{old[0]}").json()["outcomes"]["trials"] == 1
    assert client.delete(f"/objects/{first['id']}").status_code == 204
    assert client.get(f"/grasps/{old[0]}").status_code == 404
    assert client.post(f"/grasps/{old[0]}/outcomes", json=trial).status_code == 404
    engine = sa.create_engine(clean_database)
    with engine.connect() as db:
        left = [
            db.execute(sa.text(f"SELECT count(*) FROM {t}")).scalar_one() for t in ("outcomes", "grasp_tags")
        ]
    engine.dispose()
    assert left == [0, 0]
    again = client.post("/parts", files=files, data={"name": "c", "grasps_per_part": 4}).json()["object"]
    new = _grasp_ids(client, again["id"])
    assert min(new) > max(old)
    assert client.get(f"/grasps/{max(new) + 1}").status_code == 404


def test_migration_0007_down_and_up_keeps_ids_and_never_reuses_a_deleted_one(empty_url: str) -> None:
    upgrade(empty_url)
    kept, gone = _store(empty_url, ("dumbbell", sm.dumbbell()), ("capsule", sm.capsule()))
    engine = make_engine(empty_url)  # foreign keys on (SQLite), as the service runs
    with engine.begin() as db:
        blocks = db.execute(
            sa.text("SELECT first_grasp_id, data FROM grasp_blocks ORDER BY first_grasp_id")
        ).all()
        db.execute(sa.text("DELETE FROM objects WHERE id = :i"), {"i": gone})
        top = db.execute(sa.text("SELECT value FROM counters WHERE name = 'grasps'")).scalar_one()
    before = {
        first + i: record.tobytes() for first, data in blocks for i, record in enumerate(unpack_block(data))
    }
    command.downgrade(alembic_config(empty_url), "0006")
    with engine.connect() as db:
        rows = {r.id: r.data for r in db.execute(sa.text("SELECT id, data FROM grasps"))}
    upgrade(empty_url)
    with engine.connect() as db:
        after = {
            first + i: record.tobytes()
            for first, data in db.execute(sa.text("SELECT first_grasp_id, data FROM grasp_blocks"))
            for i, record in enumerate(unpack_block(data))
        }
        counter = db.execute(sa.text("SELECT value FROM counters WHERE name = 'grasps'")).scalar_one()
    engine.dispose()
    assert rows and all(rows[i] == before[i] for i in rows)  # the 0006 rows: same ids, same records
    assert after == rows
    assert counter == top > max(after)  # the deleted object's ids stay handed out
    (new,) = _store(empty_url, ("capsule", sm.capsule()))
    engine = sa.create_engine(empty_url)
    with engine.connect() as db:
        first_new = db.execute(
            sa.text("SELECT min(first_grasp_id) FROM grasp_blocks b JOIN parts p ON b.part_id = p.id "
                    "WHERE p.object_id = :o"), {"o": new}
        ).scalar_one()  # fmt: skip
    engine.dispose()
    assert first_new == top + 1
