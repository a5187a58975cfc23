"""Migration 0005 (packed storage) on a database holding 0002 rows (and 0003's knowledge of them):
every part, grasp, outcome and tag survives, and the parts' face indices become the object's labels."""

from __future__ import annotations

import json
import zlib

import numpy as np
import pytest
import sqlalchemy as sa
from alembic import command
from sqlalchemy.orm import Session

from gtp.registration import subsample
from gtp.similarity import N_BYTES, shape_distribution
from service.store import repositories
from service.store.migrate import alembic_config, upgrade
from service.store.packing import STORED_POINTS


def _insert_0002_rows(engine: sa.Engine, points: np.ndarray) -> list[dict]:
    """One object, one part (points, face indices) and three grasps as 0002 stored them; the grasps."""
    rng = np.random.default_rng(3)
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, :3, :] += rng.normal(scale=0.01, size=(3, 3, 4))  # a pose's last row is always 0 0 0 1
    grasps = [
        {
            "id": 7 + 3 * i,  # ids with gaps, as deletes leave them
            "contacts": rng.normal(size=6).tolist(),
            "normals": rng.normal(size=6).tolist(),
            "faces": [int(i), int(i) + 5],
            "width": float(rng.uniform(0.01, 0.08)),
            "quality": float(rng.uniform()),
            # the first grasp predates v2: no pose, robust quality, clearance or gripper
            "pose": None if i == 0 else json.dumps(poses[i].ravel().tolist()),
            "robust_quality": None if i == 0 else 0.97,
            "clearance": None if i == 0 else 0.004,
            "gripper": None if i == 0 else "franka",
        }
        for i in range(3)
    ]
    part = {
        "id": 5, "object_id": 2, "index": 0, "e1": 0.5, "e2": 1.0, "a1": 0.01, "a2": 0.02, "a3": 0.05,
        "rotation": json.dumps(np.eye(3).ravel().tolist()), "translation": json.dumps([0.0, 0.0, 0.1]),
        "n_faces": 3, "n_grasps": 3, "occupancy": bytes(range(256)) * (N_BYTES // 256),
        "face_indices": np.arange(3, dtype=np.int32).tobytes(), "points": points.astype(np.float32).tobytes(),
    }  # fmt: skip
    with engine.begin() as db:
        db.execute(
            sa.text(
                "INSERT INTO objects (id, name, sha256, format, n_faces, watertight) "
                "VALUES (2, 'mug', 'ab', 'stl', 3, true)"
            )
        )
        columns = ", ".join(f'"{k}"' for k in part)
        db.execute(
            sa.text(f"INSERT INTO parts ({columns}) VALUES ({', '.join(':' + k for k in part)})"), part
        )
        rows = [{**g, "contacts": json.dumps(g["contacts"]), "normals": json.dumps(g["normals"]),
                 "faces": json.dumps(g["faces"])} for g in grasps]  # fmt: skip
        db.execute(
            sa.text(
                "INSERT INTO grasps (id, part_id, contacts, normals, faces, width, quality, pose, "
                "robust_quality, clearance, gripper) VALUES (:id, 5, :contacts, :normals, :faces, "
                ":width, :quality, :pose, :robust_quality, :clearance, :gripper)"
            ),
            rows,
        )
    return grasps


def _insert_0004_knowledge(engine: sa.Engine) -> None:
    """The object's kept mesh (0003: 6 faces, the part holds faces 0-2), an outcome and tags."""
    mesh_faces = zlib.compress(np.arange(18, dtype=np.int32).tobytes())
    with engine.begin() as db:
        db.execute(sa.text("UPDATE objects SET mesh_faces = :f WHERE id = 2"), {"f": mesh_faces})
        db.execute(sa.text("INSERT INTO outcomes (grasp_id, success, source) VALUES (10, true, 'robot')"))
        db.execute(sa.text("INSERT INTO grasp_tags (grasp_id, tag) VALUES (13, 'pour')"))
        db.execute(sa.text("INSERT INTO part_tags (part_id, tag) VALUES (5, 'handle')"))


def _knowledge(engine: sa.Engine) -> tuple[list, list, list]:
    with engine.connect() as db:
        return (
            db.execute(sa.text("SELECT grasp_id, success, source FROM outcomes")).all(),
            db.execute(sa.text("SELECT grasp_id, tag FROM grasp_tags")).all(),
            db.execute(sa.text("SELECT part_id, tag FROM part_tags")).all(),
        )


def test_upgrade_from_0002_keeps_every_part_and_grasp(empty_url: str) -> None:
    upgrade(empty_url, "0002")
    engine = sa.create_engine(empty_url)
    points = np.random.default_rng(0).normal(size=(1000, 3)) * [0.01, 0.02, 0.05]
    before = _insert_0002_rows(engine, points)
    upgrade(empty_url, "0004")
    _insert_0004_knowledge(engine)
    upgrade(empty_url)
    try:
        outcomes, grasp_tags, part_tags = _knowledge(engine)
        with Session(engine) as session:
            labels = repositories.object_face_labels(session, 2)
            row = repositories.get_parts_with_grasps(session, [5])[5]
            grasps, ids = repositories.grasps_of(row)
            stored = repositories.object_grasps(session, 2)
            stored_points = repositories.points_of(row)
            d2 = repositories.shape_distribution_of(row)
            columns = {c["name"] for c in sa.inspect(session.connection()).get_columns("grasp_blocks")}
            part_columns = {c["name"] for c in sa.inspect(session.connection()).get_columns("parts")}
    finally:
        engine.dispose()
    assert ids.tolist() == [g["id"] for g in before] == stored.ids.tolist()
    # Contacts (what transfer carries over) and quality come back exactly; the rest within float32.
    assert np.array_equal(grasps.contacts.reshape(-1, 6), [g["contacts"] for g in before])
    assert np.array_equal(grasps.quality, [g["quality"] for g in before])
    np.testing.assert_allclose(grasps.normals.reshape(-1, 6), [g["normals"] for g in before], rtol=1e-6)
    assert grasps.faces.tolist() == [g["faces"] for g in before]
    assert np.isnan(stored.pose[0]).all() and np.isnan(stored.robust_quality[0])
    for i in (1, 2):
        np.testing.assert_allclose(stored.pose[i].ravel(), json.loads(before[i]["pose"]), atol=1e-7)
    assert stored.robust_quality[1:] == pytest.approx([0.97, 0.97])
    assert stored.grippers == ["franka"] * 3  # the part's label
    # The part: a bounded point sample, alignment's own, and the D2 ranking computed from all points.
    full = points.astype(np.float32).astype(np.float64)
    assert len(stored_points) == STORED_POINTS
    assert np.array_equal(stored_points, subsample(full, STORED_POINTS))
    assert np.array_equal(d2, shape_distribution(full))
    # Knowledge of the grasps and parts stays; the face indices are now the object's face labels.
    assert [tuple(r) for r in outcomes] == [(10, True, "robot")]
    assert [tuple(r) for r in grasp_tags] == [(13, "pour")] and [tuple(r) for r in part_tags] == [
        (5, "handle")
    ]
    assert labels is not None and labels.tolist() == [0, 0, 0, -1, -1, -1]
    # Structural: no JSON left for grasp arrays (gripper: only a grasp's own, null here), no face indices.
    assert columns == {"first_grasp_id", "part_id", "n_grasps", "data", "gripper"}
    assert "face_indices" not in part_columns


def test_downgrade_to_0004_gives_back_the_grasp_columns(empty_url: str) -> None:
    upgrade(empty_url, "0002")
    engine = sa.create_engine(empty_url)
    before = _insert_0002_rows(engine, np.random.default_rng(1).normal(size=(50, 3)))
    upgrade(empty_url, "0004")
    _insert_0004_knowledge(engine)
    upgrade(empty_url)
    command.downgrade(alembic_config(empty_url), "0004")
    try:
        outcomes, grasp_tags, part_tags = _knowledge(engine)
        with engine.connect() as db:
            rows = db.execute(sa.text("SELECT id, contacts, pose, gripper FROM grasps ORDER BY id")).all()
            face_indices = db.execute(sa.text("SELECT face_indices FROM parts WHERE id = 5")).scalar_one()
    finally:
        engine.dispose()
    assert np.frombuffer(face_indices, dtype=np.int32).tolist() == [0, 1, 2]
    assert len(outcomes) == len(grasp_tags) == len(part_tags) == 1
    assert [r.id for r in rows] == [g["id"] for g in before]
    contacts = [json.loads(r.contacts) if isinstance(r.contacts, str) else r.contacts for r in rows]
    assert contacts == [g["contacts"] for g in before]
    assert rows[0].pose is None and [r.gripper for r in rows] == ["franka"] * 3
    # Further down to 0002 the stored parts and grasps stay (no table rebuild cascades them away).
    command.downgrade(alembic_config(empty_url), "0002")
    engine = sa.create_engine(empty_url)
    try:
        with engine.connect() as db:
            kept = db.execute(sa.text("SELECT id FROM grasps ORDER BY id")).scalars().all()
            tables = set(sa.inspect(engine).get_table_names())
    finally:
        engine.dispose()
    assert kept == [g["id"] for g in before]
    assert "outcomes" not in tables
