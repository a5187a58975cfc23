"""The store under concurrent writers, and the migrations against the models, on the test database."""

from __future__ import annotations

import threading

import pytest
import sqlalchemy as sa
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext

from service.store import Database
from service.store.models import Base


def test_two_concurrent_posts_of_the_same_bytes_store_one_object(make_client, capsule_stl) -> None:
    clients = [make_client(), make_client()]  # two app instances: two pools, as two replicas would be
    barrier = threading.Barrier(len(clients))
    results: list[tuple[int, dict]] = []

    def post(client) -> None:
        barrier.wait()
        response = client.post(
            "/parts", files={"mesh": ("m.stl", capsule_stl)}, data={"name": "same", "grasps_per_part": 4}
        )
        results.append((response.status_code, response.json()))

    threads = [threading.Thread(target=post, args=(c,)) for c in clients]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()

    assert sorted(status for status, _ in results) == [200, 201]
    ids = {body["object"]["id"] for _, body in results}
    assert len(ids) == 1
    health = clients[0].get("/health").json()
    assert health["objects"] == 1
    assert health["parts"] == len(results[0][1]["parts"])


def test_sqlite_write_sessions_take_the_write_lock_up_front(database_url: str) -> None:
    if not database_url.startswith("sqlite"):
        pytest.skip("SQLite locking only")
    db = Database(database_url, busy_timeout_ms=0)
    other = Database(database_url, busy_timeout_ms=0)
    try:
        with db.write() as session:
            session.execute(sa.text("SELECT 1"))  # a read, yet the lock is already held
            with pytest.raises(sa.exc.OperationalError, match="locked"):
                with other.write() as session2:
                    session2.execute(sa.text("SELECT 1"))
        with db.read() as session:  # readers are never blocked by the WAL journal
            assert session.execute(sa.text("PRAGMA journal_mode")).scalar() == "wal"
            assert session.execute(sa.text("PRAGMA foreign_keys")).scalar() == 1
    finally:
        db.dispose()
        other.dispose()


def test_a_failed_write_leaves_nothing_behind(database_url: str, clean_database: str) -> None:
    db = Database(database_url)
    try:
        with pytest.raises(RuntimeError):
            with db.write() as session:
                session.execute(
                    sa.text(
                        "INSERT INTO objects (name, sha256, format, n_faces, watertight) "
                        "VALUES ('x', 'abc', 'stl', 1, true)"
                    )
                )
                raise RuntimeError("failure after the insert")
        with db.read() as session:
            assert session.execute(sa.text("SELECT count(*) FROM objects")).scalar() == 0
    finally:
        db.dispose()


def test_migrations_build_exactly_the_models(database_url: str) -> None:
    engine = sa.create_engine(database_url)
    try:
        with engine.connect() as connection:
            diff = compare_metadata(MigrationContext.configure(connection), Base.metadata)
    finally:
        engine.dispose()
    assert diff == []
