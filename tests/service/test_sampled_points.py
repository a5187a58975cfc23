"""A part's points stored as members of its object's seeded surface sample (packing.pack_sampled_points):
read back bit for bit from the kept mesh, held in full where they are not all in the sample, told apart
when the sample comes out otherwise, and written both ways by migration 0009."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import sample_meshes as sm
import sqlalchemy as sa
from alembic import command
from sqlalchemy.orm import Session

from service.app.usecases import Service, delete_object
from service.settings import Settings
from service.store import packing, repositories
from service.store.db import make_engine
from service.store.migrate import alembic_config, upgrade

MESHES = (("dumbbell", sm.dumbbell()), ("capsule", sm.capsule()))


def _values(engine: sa.Engine) -> dict[int, tuple[int, bytes]]:
    """(object id, points value) of every part, by part id."""
    with engine.connect() as db:
        rows = db.execute(sa.text("SELECT id, object_id, points FROM parts ORDER BY id")).all()
    return {int(r.id): (int(r.object_id), bytes(r.points)) for r in rows}


def _read(engine: sa.Engine) -> list[bytes]:
    """The float32 bytes of every part's points as transfer reads them (source_parts), in part order."""
    with Session(engine) as session:
        ids = sorted(_values(engine))
        parts = repositories.source_parts(session, ids)
        return [parts[i].points.astype(np.float32).tobytes() for i in ids]


@pytest.fixture()
def fresh_cache(monkeypatch: pytest.MonkeyPatch) -> None:
    """No points drawn by an earlier test: every sampled value is drawn from its mesh."""
    monkeypatch.setattr(repositories, "_SAMPLED_CACHE", repositories._SampledCache(64))


def test_stored_points_are_named_in_the_sample_and_read_back_bit_for_bit(
    empty_url: str, monkeypatch: pytest.MonkeyPatch, fresh_cache: None
) -> None:
    upgrade(empty_url)
    engine = make_engine(empty_url)
    monkeypatch.setattr(repositories, "SAMPLED_POINTS_MAX_FACES", 0)  # every mesh too large: points held
    held_ids = sm.store_meshes(empty_url, *MESHES)
    held = _values(engine)
    assert all(packing.sampled_by(v) is None and len(v) > 400 for _, v in held.values())
    held_points = _read(engine)
    service = Service.from_settings(Settings(database_url=empty_url))
    for object_id in held_ids:
        delete_object(service, object_id)
    service.close()
    monkeypatch.undo()
    monkeypatch.setattr(repositories, "_SAMPLED_CACHE", repositories._SampledCache(64))
    sm.store_meshes(empty_url, *MESHES)
    named = _values(engine)
    assert len(named) == len(held)
    assert all(
        packing.sampled_by(v) == (packing.SURFACE_SAMPLE_SEED, 3000) and len(v) < 400
        for _, v in named.values()
    )
    assert _read(engine) == held_points  # drawn from the mesh: what transfer reads is unchanged
    assert _read(engine) == held_points  # and again, from the cache
    with Session(engine) as session:  # the viewer's reader
        rows = repositories.get_parts_with_grasps(session, sorted(named))
        viewed = [repositories.points_of(rows[i]).astype(np.float32).tobytes() for i in sorted(named)]
    assert viewed == held_points
    engine.dispose()


def test_points_not_all_in_the_sample_in_its_order_are_held() -> None:
    vertices, faces = sm.capsule().vertices, sm.capsule().faces
    sample = packing.object_sample(vertices, faces, seed=0, n=3000)
    points = sample.points[[3, 10, 400, 2999]]
    assert packing.pack_sampled_points(points, sample) is not None
    nudged = points.copy()
    nudged[2, 1] = np.nextafter(nudged[2, 1], np.float32(1.0))
    assert packing.pack_sampled_points(nudged, sample) is None  # one float32 ulp off
    assert packing.pack_sampled_points(points[::-1], sample) is None  # order is kept, so it must match
    other = packing.object_sample(vertices, faces, seed=1, n=3000)
    assert packing.pack_sampled_points(points, other) is None


def test_points_drawn_otherwise_than_when_stored_are_told(
    empty_url: str, monkeypatch: pytest.MonkeyPatch, fresh_cache: None, caplog: pytest.LogCaptureFixture
) -> None:
    upgrade(empty_url)
    sm.store_meshes(empty_url, *MESHES)
    engine = make_engine(empty_url)
    true_sample = packing.object_sample

    def drifted(vertices, faces, seed, n):  # a sample a changed library might draw
        sample = true_sample(vertices, faces, seed, n)
        return packing.ObjectSample(seed, n, sample.points * np.float32(1.0 + 1e-6))

    monkeypatch.setattr(packing, "object_sample", drifted)
    with caplog.at_level(logging.WARNING, logger="service.store.repositories"):
        read = _read(engine)
    assert len(read) == len(_values(engine))
    assert "differ from those stored" in caplog.text
    engine.dispose()


def test_migration_0009_writes_the_points_both_ways(empty_url: str, fresh_cache: None) -> None:
    upgrade(empty_url)
    sm.store_meshes(empty_url, *MESHES)
    engine = make_engine(empty_url)
    head, points = _values(engine), _read(engine)
    assert all(packing.sampled_by(v) is not None for _, v in head.values())
    command.downgrade(alembic_config(empty_url), "0008")
    old = _values(engine)
    assert all(v[:3] == b"gp\x01" for _, v in old.values())  # LZMA2 points, as 0008 wrote them
    assert [packing.unpack_points(old[i][1]).tobytes() for i in sorted(old)] == points
    upgrade(empty_url)
    assert _values(engine) == head  # the very values again
    engine.dispose()
