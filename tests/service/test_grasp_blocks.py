"""Grasps stored in blocks (grasp_blocks, service.store.packing.pack_block): every record comes back bit
for bit, a grasp id is never handed out twice (not after a delete, not across migration 0007), and a
deleted object takes its grasps' outcomes and tags with it. Normals that are the kept mesh's face normals
are left out of a block and given back bit for bit (migration 0008 repacks blocks both ways)."""

from __future__ import annotations

import numpy as np
import pytest
import sample_meshes as sm
import sqlalchemy as sa
from alembic import command
from sqlalchemy.orm import Session

from gtp import tol
from gtp.poses import poses_from_contacts, roll_angles
from gtp.similarity import D2_BINS, d2_counts, shape_distribution
from service.store import repositories
from service.store.db import make_engine
from service.store.meshpack import unpack_mesh
from service.store.migrate import alembic_config, upgrade
from service.store.packing import (
    GRASP_RECORD,
    face_normals_of,
    normals_left_out,
    pack_block,
    pack_grasps,
    pack_points,
    pack_shape_distribution,
    unpack_block,
    unpack_points,
    unpack_shape_distribution,
)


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


def _on_faces(records: np.ndarray, n_faces: int = 9000, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The records with each normal that of its face in a mesh's (n_faces, 3) float32 face normals."""
    rng = np.random.default_rng(seed)
    face_normals = rng.normal(size=(n_faces, 3)).astype(np.float32)
    records = records.copy()
    records["normals"] = face_normals[records["faces"]]
    return records, face_normals


def test_normals_that_are_the_kept_meshs_face_normals_are_left_out_and_given_back() -> None:
    records, face_normals = _on_faces(_records(64))
    value = pack_block(records, 0.1034, tol.ROLLS, face_normals)
    assert normals_left_out(value)
    assert len(value) < len(pack_block(records, 0.1034, tol.ROLLS)) - 64 * 6  # 24 raw bytes a grasp
    assert unpack_block(value, face_normals=face_normals).tobytes() == records.tobytes()
    # A reader of contacts and quality (transfer) needs no mesh: only the normals are missing.
    quick = unpack_block(value)
    assert np.isnan(quick["normals"]).all()
    for name in ("contacts", "quality", "faces", "robust_quality", "clearance", "pose"):
        assert quick[name].tobytes() == records[name].tobytes()


def test_a_block_with_any_other_normal_keeps_them_all() -> None:
    records, face_normals = _on_faces(_records(64))
    records["normals"][5, 1, 2] = np.nextafter(records["normals"][5, 1, 2], np.float32(9))  # one ulp
    value = pack_block(records, 0.1034, tol.ROLLS, face_normals)
    assert not normals_left_out(value)
    assert unpack_block(value).tobytes() == records.tobytes()


def test_points_come_back_bit_for_bit_and_values_written_with_zlib_still_read() -> None:
    import zlib

    points = np.random.default_rng(2).normal(scale=0.03, size=(400, 3)).astype(np.float32)
    assert unpack_points(pack_points(points)).tobytes() == points.tobytes()
    planes = np.ascontiguousarray(points.T).reshape(-1).view(np.uint8).reshape(-1, 4).T
    assert unpack_points(zlib.compress(planes.tobytes(), 9)).tobytes() == points.tobytes()
    # A D2 histogram is stored as its pair counts and read back as the very histogram ranking computes.
    for sample in (points, points[:1], np.zeros((5, 3), np.float32)):
        value = pack_shape_distribution(d2_counts(sample))
        assert len(value) == 2 * D2_BINS
        assert unpack_shape_distribution(value).tobytes() == shape_distribution(sample).tobytes()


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


def _records_by_id(engine: sa.Engine) -> dict[int, bytes]:
    """Every stored grasp's record by id, with the normals its block left out from the kept mesh."""
    with engine.connect() as db:
        rows = db.execute(
            sa.text("SELECT b.first_grasp_id, b.data, o.mesh FROM grasp_blocks b "
                    "JOIN parts p ON b.part_id = p.id JOIN objects o ON p.object_id = o.id")
        ).all()  # fmt: skip
    out = {}
    for first, data, mesh in rows:
        kept = unpack_mesh(mesh)
        records = unpack_block(data, face_normals=face_normals_of(kept.vertices, kept.faces))
        out.update({first + i: record.tobytes() for i, record in enumerate(records)})
    return out


def test_migration_0007_down_and_up_keeps_ids_and_never_reuses_a_deleted_one(empty_url: str) -> None:
    upgrade(empty_url)
    kept, gone = sm.store_meshes(empty_url, ("dumbbell", sm.dumbbell()), ("capsule", sm.capsule()))
    engine = make_engine(empty_url)  # foreign keys on (SQLite), as the service runs
    with engine.begin() as db:
        db.execute(sa.text("DELETE FROM objects WHERE id = :i"), {"i": gone})
        top = db.execute(sa.text("SELECT value FROM counters WHERE name = 'grasps'")).scalar_one()
    before = _records_by_id(engine)
    command.downgrade(alembic_config(empty_url), "0006")
    with engine.connect() as db:
        rows = {r.id: r.data for r in db.execute(sa.text("SELECT id, data FROM grasps"))}
    upgrade(empty_url)
    after = _records_by_id(engine)
    with engine.connect() as db:
        counter = db.execute(sa.text("SELECT value FROM counters WHERE name = 'grasps'")).scalar_one()
    engine.dispose()
    assert rows and all(rows[i] == before[i] for i in rows)  # the 0006 rows: same ids, same records
    assert after == rows
    assert counter == top > max(after)  # the deleted object's ids stay handed out
    (new,) = sm.store_meshes(empty_url, ("capsule", sm.capsule()))
    engine = sa.create_engine(empty_url)
    with engine.connect() as db:
        first_new = db.execute(
            sa.text("SELECT min(first_grasp_id) FROM grasp_blocks b JOIN parts p ON b.part_id = p.id "
                    "WHERE p.object_id = :o"), {"o": new}
        ).scalar_one()  # fmt: skip
    engine.dispose()
    assert first_new == top + 1


def test_migration_0008_down_and_up_keeps_every_record_and_the_reported_normals(empty_url: str) -> None:
    upgrade(empty_url)
    sm.store_meshes(empty_url, ("dumbbell", sm.dumbbell()), ("capsule", sm.capsule()))
    engine = make_engine(empty_url)
    before = _records_by_id(engine)

    def values() -> tuple[list[bytes], list[bytes], list[bytes]]:
        with engine.connect() as db:
            data = list(
                db.execute(sa.text("SELECT data FROM grasp_blocks ORDER BY first_grasp_id")).scalars()
            )
            parts = db.execute(sa.text("SELECT points, shape_distribution FROM parts ORDER BY id")).all()
        return data, [p.points for p in parts], [p.shape_distribution for p in parts]

    head = values()
    data, _, d2 = head
    with Session(engine) as session:  # as the service reads them, named in their object's sample or not
        rows = session.execute(sa.text("SELECT id, object_id, points FROM parts ORDER BY id")).all()
        read = repositories.stored_points(session, {r.id: (r.object_id, r.points) for r in rows})
        points = [pack_points(read[r.id].astype(np.float32)) for r in rows]
    assert data and all(normals_left_out(d) for d in data)  # planned grasps: normals of their faces
    assert all(len(v) == 2 * D2_BINS for v in d2)  # uint16 counts
    command.downgrade(alembic_config(empty_url), "0007")
    old_data, old_points, old_d2 = values()
    assert not any(normals_left_out(d) for d in old_data)
    assert all(p[:1] == b"\x78" for p in old_points)  # zlib, as 0007 wrote them
    assert [unpack_points(p).tobytes() for p in old_points] == [unpack_points(p).tobytes() for p in points]
    # The float64 histograms as 0007 stored them, equal to the ones the counts give.
    assert [np.frombuffer(v, "<f8").tobytes() for v in old_d2] == [
        unpack_shape_distribution(v).tobytes() for v in d2
    ]
    with engine.connect() as db:
        old = {
            first + i: record.tobytes()
            for first, value in db.execute(sa.text("SELECT first_grasp_id, data FROM grasp_blocks"))
            for i, record in enumerate(unpack_block(value))
        }
    assert old == before  # 0007's reader, without any mesh, gets every record
    assert sum(map(len, old_data)) > sum(map(len, data))
    upgrade(empty_url)
    assert _records_by_id(engine) == before
    assert values() == head  # the very values, points named in their sample again
    engine.dispose()
