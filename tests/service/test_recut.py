"""`gtp recut`: stored objects cut again with the current segmentation, their grasps planned afresh, the
object's id kept, and knowledge attached to old grasps never dropped without --force."""

from __future__ import annotations

import numpy as np
import pytest
import sample_meshes as sm
import sqlalchemy as sa
import trimesh

import service.app.usecases as usecases
from gtp.segmentation import Part, Segmentation, segment_mesh
from service.app.recut import recut_stored
from service.app.usecases import Service
from service.cli import main
from service.settings import Settings
from service.store import packing, repositories
from service.store.migrate import upgrade


def _one_part(service: Service, mesh: trimesh.Trimesh) -> Segmentation:
    """An older cut: the whole mesh one part."""
    seg = segment_mesh(mesh)
    points = np.concatenate([p.points for p in seg.parts])
    whole = Part(0, seg.parts[0].superquadric, np.arange(len(mesh.faces)), points, seg.parts[0].error)
    return Segmentation((whole,), np.zeros(len(mesh.faces), dtype=np.int64))


@pytest.fixture()
def stored_once(empty_url: str, monkeypatch: pytest.MonkeyPatch) -> tuple[str, int]:
    """A database with a dumbbell stored under an older cut (one part)."""
    upgrade(empty_url)
    monkeypatch.setattr(usecases, "segment", _one_part)
    [object_id] = sm.store_meshes(empty_url, ("dumbbell", sm.dumbbell()))
    monkeypatch.undo()
    return empty_url, object_id


def _service(url: str) -> Service:
    return Service.from_settings(Settings(database_url=url, grasps_per_part=4))


def _grasp_ids(service: Service) -> list[int]:
    with service.db.read() as session:
        rows = session.execute(sa.text("SELECT first_grasp_id, n_grasps FROM grasp_blocks")).all()
    return sorted(g for first, n in rows for g in range(first, first + n))


def test_recut_gives_the_current_cut_keeps_the_id_and_then_changes_nothing(stored_once) -> None:
    url, object_id = stored_once
    service = _service(url)
    try:
        old_grasps = _grasp_ids(service)
        with service.db.read() as session:
            assert len(repositories.get_object(session, object_id).parts) == 1
        [done] = recut_stored(service, grasps_per_part=4, mu=0.5)
        assert (done.object_id, done.state, done.parts_before) == (object_id, "recut", 1)
        with service.db.read() as session:
            row = repositories.get_object(session, object_id)
            stored = repositories.stored_mesh(session, object_id)
            values = session.execute(sa.text("SELECT points FROM parts")).scalars().all()
            parts = repositories.source_parts(session, [p.id for p in row.parts])
        mesh = trimesh.Trimesh(stored.vertices, stored.faces, process=False)
        expected = segment_mesh(mesh)
        assert np.array_equal(stored.labels, expected.face_labels)
        assert len(row.parts) == len(expected.parts) == done.parts_after > 1
        # The new parts' points are named in the grid sample and read back as segmentation drew them.
        assert all(packing.sampled_by(bytes(v)) == (packing.SURFACE_SAMPLE_SEED, 3000) for v in values)
        for part_row, part in zip(row.parts, expected.parts, strict=True):
            drawn = np.asarray(part.points, dtype=np.float32)
            assert np.isin(parts[part_row.id].points.astype(np.float32).view("V12"), drawn.view("V12")).all()
        new_grasps = _grasp_ids(service)
        assert new_grasps and min(new_grasps) > max(old_grasps)  # new ids, never reused
        [again] = recut_stored(service, grasps_per_part=4, mu=0.5)
        assert again.state == "unchanged" and _grasp_ids(service) == new_grasps
    finally:
        service.close()


def test_an_object_whose_grasps_have_outcomes_is_kept_unless_forced(stored_once) -> None:
    url, object_id = stored_once
    service = _service(url)
    try:
        grasp = _grasp_ids(service)[0]
        with service.db.write() as session:
            repositories.add_outcomes(session, [grasp], [True], source="robot")
        [kept] = recut_stored(service, grasps_per_part=4, mu=0.5)
        assert kept.state == "kept" and _grasp_ids(service)[0] == grasp
        [done] = recut_stored(service, grasps_per_part=4, mu=0.5, force=True)
        assert done.state == "recut"
        with service.db.read() as session:
            left = session.execute(sa.text("SELECT count(*) FROM outcomes")).scalar()
        assert left == 0
    finally:
        service.close()


def test_the_command_says_what_it_would_do_and_does_it(stored_once, monkeypatch, capsys) -> None:
    url, object_id = stored_once
    monkeypatch.setenv("GTP_DATABASE_URL", url)
    monkeypatch.setenv("GTP_GRASPS_PER_PART", "4")
    assert main(["recut", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert f"object {object_id} dumbbell: would be cut again (1 parts" in out
    assert "1 to cut again, 0 unchanged" in out
    assert main(["recut"]) == 0
    assert "1 cut again, 0 unchanged" in capsys.readouterr().out
    assert main(["recut", "--objects", str(object_id)]) == 0
    assert "0 cut again, 1 unchanged" in capsys.readouterr().out
