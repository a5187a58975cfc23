"""The kept mesh of a stored object (objects.mesh, service.store.meshpack) comes back exactly as it
was uploaded, cleaned and put in storage form, with the part of every face; and migration 0006, which
packs it, keeps every object, part and grasp both ways."""

from __future__ import annotations

import json
import zlib

import numpy as np
import pytest
import sample_meshes as sm
import sqlalchemy as sa
from alembic import command
from sqlalchemy.orm import Session

from gtp.meshfile import for_storage, in_storage_form, load_mesh
from gtp.segmentation import segment_mesh
from service.app.usecases import Service, store_upload
from service.settings import Settings
from service.store import repositories
from service.store.meshpack import pack_mesh, unpack_mesh
from service.store.migrate import alembic_config, upgrade
from tests.meshes import example_mesh


def _bits(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.int64)


# ---- the codec ----------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["float32", "float64"])
def test_a_packed_mesh_comes_back_bit_for_bit(kind: str) -> None:
    rng = np.random.default_rng(0)
    vertices = rng.normal(size=(3000, 3))
    if kind == "float32":
        vertices = vertices.astype(np.float32).astype(np.float64)
    vertices[0] = [-0.0, 0.0, 1e-310]  # the sign of zero and a subnormal survive
    faces = rng.integers(0, 100_000, size=(5000, 3))  # far jumps: 32-bit deltas
    labels = rng.integers(-1, 300, size=5000)  # over 127 parts: int16 labels
    mesh = unpack_mesh(pack_mesh(vertices, faces, labels))
    assert mesh.vertices is not None and mesh.faces is not None and mesh.labels is not None
    assert mesh.vertices.dtype == np.float64 and np.array_equal(_bits(mesh.vertices), _bits(vertices))
    assert mesh.faces.dtype == np.int64 and np.array_equal(mesh.faces, faces)
    assert np.array_equal(mesh.labels, labels)


def test_a_packed_mesh_keeps_what_is_absent_absent() -> None:
    faces = np.arange(18).reshape(6, 3)
    only_faces = unpack_mesh(pack_mesh(None, faces, None))
    assert only_faces.vertices is None and only_faces.labels is None
    assert only_faces.faces is not None and np.array_equal(only_faces.faces, faces)
    empty = unpack_mesh(pack_mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=int), np.zeros(0, dtype=int)))
    assert empty.vertices is not None and empty.vertices.shape == (0, 3)
    assert empty.faces is not None and empty.faces.shape == (0, 3)
    with pytest.raises(ValueError, match="not a packed mesh"):
        unpack_mesh(zlib.compress(b"\0" * 64))
    with pytest.raises(ValueError, match="not a packed mesh"):
        unpack_mesh(b"gm")


def _storage_form_of(mesh):
    return in_storage_form(mesh.vertices, mesh.faces)


def test_a_mesh_in_storage_form_packs_smaller_and_comes_back_bit_for_bit() -> None:
    from gtp.catalog import door_handle_extender

    mesh = door_handle_extender().mesh  # a union of bodies, as scans are: no regular rings of vertices
    form = _storage_form_of(mesh)
    labels = np.arange(len(form.faces)) * 3 // len(form.faces)
    value = pack_mesh(form.vertices, form.faces, labels)
    assert value[2] == 2  # format version 2: grid vertices, walked faces
    back = unpack_mesh(value)
    assert back.vertices is not None and np.array_equal(_bits(back.vertices), _bits(form.vertices))
    assert back.faces is not None and np.array_equal(back.faces, form.faces)
    assert back.labels is not None and np.array_equal(back.labels, labels)
    # The same mesh as it came (float64 off the grid, faces in their own order) takes version 1.
    as_given = pack_mesh(mesh.vertices, mesh.faces, labels)
    assert as_given[2] == 1 and len(value) < 0.65 * len(as_given)


def test_a_scan_in_storage_form_packs_in_about_half_the_bytes() -> None:
    loaded = load_mesh(example_mesh("wt_nut_screwdriver").read_bytes(), "ply", max_faces=10**6)
    kept = for_storage(loaded).mesh
    value = pack_mesh(kept.vertices, kept.faces, None)
    assert len(value) < 0.6 * len(pack_mesh(loaded.mesh.vertices, loaded.mesh.faces, None))
    back = unpack_mesh(value)
    assert back.vertices is not None and np.array_equal(_bits(back.vertices), _bits(kept.vertices))


def test_either_half_of_version_2_applies_alone() -> None:
    from gtp.catalog import screwdriver

    form = _storage_form_of(screwdriver().mesh)
    shuffled = form.faces[np.random.default_rng(0).permutation(len(form.faces))]
    off_grid = form.vertices + 1e-9 * np.random.default_rng(1).normal(size=form.vertices.shape)
    for vertices, faces in ((form.vertices, shuffled), (off_grid, form.faces)):
        value = pack_mesh(vertices, faces, None)
        back = unpack_mesh(value)
        assert value[2] == 2 and back.faces is not None and np.array_equal(back.faces, faces)
        assert back.vertices is not None and np.array_equal(_bits(back.vertices), _bits(vertices))
    with pytest.raises(ValueError):
        unpack_mesh(value[:-8])


# ---- through the service ------------------------------------------------------------------------
@pytest.mark.parametrize("fmt", ["stl", "obj"])  # float32 (STL) and decimal (OBJ: float64) vertices
def test_the_stored_mesh_is_the_uploaded_mesh_cleaned_in_storage_form(clean_database: str, fmt: str) -> None:
    data = sm.export(sm.dumbbell(), fmt)
    service = Service.from_settings(Settings(database_url=clean_database, grasps_per_part=4))
    try:
        stored, loaded = store_upload(service, data, fmt, name="dumbbell", category=None, grasps_per_part=4,
                                      mu=0.5)  # fmt: skip
        with service.db.read() as session:
            mesh = repositories.object_mesh(session, stored.row.id)
            labels = repositories.object_face_labels(session, stored.row.id)
    finally:
        service.close()
    cleaned = load_mesh(data, fmt, max_faces=10**6)
    kept = for_storage(cleaned).mesh
    assert mesh is not None and labels is not None
    vertices, faces = mesh
    assert np.array_equal(_bits(vertices), _bits(kept.vertices))
    assert np.array_equal(faces, kept.faces)
    # The parts were cut from the kept mesh itself.
    assert np.array_equal(labels, segment_mesh(kept, seed=0).face_labels)
    assert np.array_equal(loaded.mesh.faces, cleaned.mesh.faces)


# ---- migration 0006 -----------------------------------------------------------------------------
def _snapshot(url: str) -> dict:
    """Everything a user gets back of every stored object: mesh, labels, parts, grasps, outcomes, tags."""
    engine = sa.create_engine(url)
    found: dict = {}
    try:
        with Session(engine) as session:
            for obj in repositories.list_objects(session, limit=100, offset=0):
                part_ids = [p.id for p in repositories.get_parts_of_object(session, obj.id)]
                rows = repositories.get_parts_with_grasps(session, part_ids)
                grasps = repositories.object_grasps(session, obj.id)
                found[obj.id] = {
                    "mesh": repositories.stored_mesh(session, obj.id),
                    "points": {i: repositories.points_of(rows[i]) for i in part_ids},
                    "frames": {i: _frame(repositories.superquadric_of(rows[i])) for i in part_ids},
                    "grasp_ids": grasps.ids.tolist(),
                    "contacts": grasps.grasps.contacts,
                    "pose": grasps.pose,
                    "grippers": grasps.grippers,
                }
        with engine.connect() as db:
            found["outcomes"] = db.execute(
                sa.text("SELECT grasp_id, success FROM outcomes ORDER BY id")
            ).all()
            found["tags"] = db.execute(sa.text("SELECT grasp_id, tag FROM grasp_tags ORDER BY 1, 2")).all()
    finally:
        engine.dispose()
    return found


def _frame(sq) -> list[float]:  # type: ignore[no-untyped-def]
    return [*sq.rotation.ravel().tolist(), *sq.translation.tolist()]


def _same_mesh(a, b) -> bool:  # type: ignore[no-untyped-def]
    if a is None or b is None:
        return a is b
    return all(
        (x is None and y is None) or (x is not None and y is not None and np.array_equal(x, y))
        for x, y in ((a.vertices, b.vertices), (a.faces, b.faces), (a.labels, b.labels))
    )


def _assert_same(before: dict, after: dict) -> None:
    assert before.keys() == after.keys()
    assert before["outcomes"] == after["outcomes"] and before["tags"] == after["tags"]
    for key in before.keys() - {"outcomes", "tags"}:
        b, a = before[key], after[key]
        assert _same_mesh(b["mesh"], a["mesh"]), key
        assert b["grasp_ids"] == a["grasp_ids"] and b["grippers"] == a["grippers"]
        assert np.array_equal(b["contacts"], a["contacts"])
        assert np.array_equal(b["pose"], a["pose"], equal_nan=True)
        assert b["points"].keys() == a["points"].keys()
        assert all(np.array_equal(b["points"][i], a["points"][i]) for i in b["points"])
        assert b["frames"] == a["frames"]


def test_migration_0006_down_and_up_keeps_every_object_part_and_grasp(empty_url: str) -> None:
    upgrade(empty_url)
    service = Service.from_settings(Settings(database_url=empty_url, grasps_per_part=4))
    try:
        for fmt, mesh in (("stl", sm.dumbbell()), ("obj", sm.capsule())):
            store_upload(
                service, sm.export(mesh, fmt), fmt, name=fmt, category=None, grasps_per_part=4, mu=0.5
            )
    finally:
        service.close()
    engine = sa.create_engine(empty_url)
    with engine.begin() as db:
        first = db.execute(sa.text("SELECT MIN(first_grasp_id) FROM grasp_blocks")).scalar_one()
        db.execute(
            sa.text("INSERT INTO outcomes (grasp_id, success, source) VALUES (:g, true, 'robot')"),
            {"g": first},
        )
        db.execute(sa.text("INSERT INTO grasp_tags (grasp_id, tag) VALUES (:g, 'pour')"), {"g": first})
        # An object stored before its mesh was kept (no value at all).
        db.execute(sa.text("INSERT INTO objects (name, sha256, format, n_faces, watertight) "
                           "VALUES ('old', 'cd', 'stl', 3, true)"))  # fmt: skip
    engine.dispose()
    before = _snapshot(empty_url)
    command.downgrade(alembic_config(empty_url), "0005")
    engine = sa.create_engine(empty_url)
    try:
        with engine.connect() as db:
            columns = {c["name"] for c in sa.inspect(db).get_columns("objects")}
            old = db.execute(sa.text("SELECT id, mesh_vertices, mesh_faces, face_labels FROM objects")).all()
            n_grasps = db.execute(sa.text("SELECT COUNT(*) FROM grasps")).scalar_one()
            old_parts = db.execute(
                sa.text("SELECT id, object_id, points, rotation, translation FROM parts")
            ).all()
    finally:
        engine.dispose()
    assert "mesh" not in columns and {"mesh_vertices", "mesh_faces", "face_labels"} <= columns
    assert n_grasps == sum(len(v["grasp_ids"]) for k, v in before.items() if isinstance(k, int))
    for row in old:  # 0005's own encoding: zlib float64, int32, int16
        kept = before[row.id]["mesh"]
        if kept is None:
            assert row.mesh_vertices is row.mesh_faces is row.face_labels is None
            continue
        vertices = np.frombuffer(zlib.decompress(row.mesh_vertices), dtype="<f8").reshape(-1, 3)
        assert np.array_equal(_bits(vertices), _bits(kept.vertices))
        assert np.array_equal(
            np.frombuffer(zlib.decompress(row.mesh_faces), "<i4").reshape(-1, 3), kept.faces
        )
        assert np.array_equal(np.frombuffer(zlib.decompress(row.face_labels), "<i2"), kept.labels)
    assert len(old_parts) == sum(len(v["points"]) for k, v in before.items() if isinstance(k, int))
    for part in old_parts:  # 0005's raw float32 points and JSON frame
        points = np.frombuffer(part.points, dtype="<f4").reshape(-1, 3).astype(np.float64)
        assert np.array_equal(points, before[part.object_id]["points"][part.id])
        frame = [json.loads(x) if isinstance(x, str) else x for x in (part.rotation, part.translation)]
        assert [*frame[0], *frame[1]] == before[part.object_id]["frames"][part.id]
    upgrade(empty_url)
    _assert_same(before, _snapshot(empty_url))


def test_migration_0006_packs_partly_kept_meshes_as_they_were(empty_url: str) -> None:
    """0005 rows with all three columns (float64 vertices), with faces only, and with none."""
    upgrade(empty_url, "0005")
    rng = np.random.default_rng(4)
    vertices, faces = rng.normal(size=(40, 3)), rng.integers(0, 40, size=(70, 3))
    labels = rng.integers(-1, 3, size=70)
    packed = {
        "v": zlib.compress(vertices.astype("<f8").tobytes()),
        "f": zlib.compress(faces.astype("<i4").tobytes()),
        "l": zlib.compress(labels.astype("<i2").tobytes()),
    }
    engine = sa.create_engine(empty_url)
    insert = sa.text(
        "INSERT INTO objects (id, name, sha256, format, n_faces, watertight, mesh_vertices, mesh_faces, "
        "face_labels) VALUES (:id, 'o', :sha, 'stl', 70, true, :v, :f, :l)"
    )
    with engine.begin() as db:
        db.execute(insert, {"id": 1, "sha": "a", **packed})
        db.execute(insert, {"id": 2, "sha": "b", "v": None, "f": packed["f"], "l": None})
        db.execute(insert, {"id": 3, "sha": "c", "v": None, "f": None, "l": None})
    engine.dispose()
    upgrade(empty_url)
    engine = sa.create_engine(empty_url)
    try:
        with Session(engine) as session:
            full, faces_only, none = (repositories.stored_mesh(session, i) for i in (1, 2, 3))
            mesh = repositories.object_mesh(session, 2)
    finally:
        engine.dispose()
    assert full is not None and full.vertices is not None and full.faces is not None
    assert np.array_equal(_bits(full.vertices), _bits(vertices)) and np.array_equal(full.faces, faces)
    assert full.labels is not None and np.array_equal(full.labels, labels)
    assert faces_only is not None and faces_only.vertices is None and faces_only.labels is None
    assert faces_only.faces is not None and np.array_equal(faces_only.faces, faces)
    assert mesh is None and none is None
    command.downgrade(alembic_config(empty_url), "0005")
    engine = sa.create_engine(empty_url)
    try:
        with engine.connect() as db:
            rows = db.execute(
                sa.text("SELECT mesh_vertices, mesh_faces, face_labels FROM objects ORDER BY id")
            )
            back = [tuple(None if x is None else zlib.decompress(x) for x in row) for row in rows]
    finally:
        engine.dispose()
    raw = tuple(zlib.decompress(packed[k]) for k in "vfl")
    assert back == [raw, (None, raw[1], None), (None, None, None)]
