"""Fixtures for service tests: a real database migrated by Alembic, and an httpx client to the app.

The database comes from GTP_TEST_DATABASE_URL (e.g. a fresh Postgres database in CI); without it, a
SQLite file in a temporary folder. Every test starts with the tables emptied.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
import sqlalchemy as sa
from sample_meshes import capsule, export

from service.api.application import create_app
from service.settings import Settings
from service.store.migrate import upgrade

if TYPE_CHECKING:
    from fastapi.testclient import TestClient


def pytest_configure(config: pytest.Config) -> None:
    # Starlette's TestClient is built on httpx and says so on import; the tests use it on purpose.
    config.addinivalue_line("filterwarnings", "ignore:Using `httpx` with `starlette.testclient`")


@pytest.fixture(scope="session")
def database_url(tmp_path_factory: pytest.TempPathFactory) -> str:
    url = os.environ.get("GTP_TEST_DATABASE_URL")
    if not url:
        url = f"sqlite:///{tmp_path_factory.mktemp('db') / 'gtp-test.db'}"
    upgrade(url)
    return url


@pytest.fixture()
def empty_url(tmp_path: Path) -> Iterator[str]:
    """A database of its own, empty: a SQLite file, or a fresh database beside GTP_TEST_DATABASE_URL's."""
    base = os.environ.get("GTP_TEST_DATABASE_URL")
    if not base or base.startswith("sqlite"):
        yield f"sqlite:///{tmp_path / 'migration.db'}"
        return
    url = sa.make_url(base)
    name = f"{url.database}_mig{os.getpid()}"
    admin = sa.create_engine(url, isolation_level="AUTOCOMMIT")
    with admin.connect() as db:
        db.execute(sa.text(f"CREATE DATABASE {name}"))
    try:
        yield url.set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as db:
            db.execute(sa.text(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)"))
        admin.dispose()


@pytest.fixture()
def clean_database(database_url: str) -> str:
    engine = sa.create_engine(database_url)
    with engine.begin() as connection:
        for table in (
            "outcomes",
            "grasp_tags",
            "part_tags",
            "grasp_blocks",
            "parts",
            "jobs",
            "objects",
            "hands",
        ):
            connection.execute(sa.text(f"DELETE FROM {table}"))
    engine.dispose()
    return database_url


@pytest.fixture()
def make_client(clean_database: str) -> Iterator[Callable[..., TestClient]]:
    """A factory of clients to a fresh app; keyword arguments override settings."""
    from fastapi.testclient import TestClient

    made: list[TestClient] = []

    def make(**overrides: object) -> TestClient:
        settings = Settings(database_url=clean_database, **overrides)  # type: ignore[arg-type]
        client = TestClient(create_app(settings))
        made.append(client)
        return client

    yield make
    for client in made:
        client.app.state.service.close()  # type: ignore[attr-defined]
        client.close()


@pytest.fixture()
def client(make_client: Callable[..., TestClient]) -> TestClient:
    return make_client()


@pytest.fixture()
def capsule_stl() -> bytes:
    return export(capsule(), "stl")


@pytest.fixture()
def segment_calls(monkeypatch) -> list[int]:
    """One entry per segmentation the service runs: segment_mesh counted where the query-mesh cache
    (which every segmenting path goes through) looks it up."""
    import gtp.segmentation
    import service.infra.mesh_cache

    calls: list[int] = []
    real = gtp.segmentation.segment_mesh

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(service.infra.mesh_cache, "segment_mesh", counting)
    return calls
