"""Simulated trials of stored grasps: `gtp simulate` and GTP_SIMULATE record one outcome per posed grasp."""

from __future__ import annotations

import pytest
import sample_meshes as sm
import sqlalchemy as sa

from service.cli import main
from service.settings import Settings
from service.store.models import OutcomeRow
from service.usecases import Service, read_mesh, store_object

pytest.importorskip(
    "pybullet",
    reason="pybullet is not installed: the shake test needs the sim extra (pip install 'gtp[sim]')",
)


def store_box(service: Service) -> int:
    data = sm.export(sm.box((0.04, 0.05, 0.06)), "ply")
    loaded = read_mesh(service, data, "ply")
    stored = store_object(
        service, data, loaded, name="box", category="box", grasps_per_part=2, mu=0.5, gripper="franka"
    )
    return stored.row.id


def outcomes(url: str) -> list[tuple[int, str]]:
    engine = sa.create_engine(url)
    with engine.connect() as connection:
        rows = connection.execute(sa.select(OutcomeRow.grasp_id, OutcomeRow.source)).all()
    engine.dispose()
    return [(int(g), s) for g, s in rows]


def posed_grasp_ids(url: str, object_id: int) -> set[int]:
    from service.store import repositories

    service = Service.from_settings(Settings(database_url=url))
    with service.db.read() as session:
        grasps = repositories.object_grasps(session, object_id)
    service.close()
    return {int(i) for i, pose in zip(grasps.ids, grasps.pose, strict=True) if pose[3, 3] == 1.0}


def test_gtp_simulate_records_one_outcome_per_posed_grasp(clean_database, monkeypatch, capsys) -> None:
    service = Service.from_settings(Settings(database_url=clean_database))
    object_id = store_box(service)
    service.close()
    assert outcomes(clean_database) == []
    monkeypatch.setenv("GTP_DATABASE_URL", clean_database)
    assert main(["simulate", str(object_id), "--no-progress"]) == 0
    assert f"object {object_id}:" in capsys.readouterr().out
    recorded = outcomes(clean_database)
    ids = posed_grasp_ids(clean_database, object_id)
    assert ids and sorted(g for g, _ in recorded) == sorted(ids)
    assert {s for _, s in recorded} == {"simulation"}


def test_gtp_simulate_errors_are_one_line(clean_database, monkeypatch, capsys) -> None:
    monkeypatch.setenv("GTP_DATABASE_URL", clean_database)
    assert main(["simulate", "999999", "--no-progress"]) == 2
    assert "there is no object 999999" in capsys.readouterr().err
    assert main(["simulate"]) == 2
    assert "--all" in capsys.readouterr().err


def test_gtp_simulate_setting_records_outcomes_at_ingest(clean_database) -> None:
    service = Service.from_settings(Settings(database_url=clean_database, simulate=True))
    object_id = store_box(service)
    service.close()
    recorded = outcomes(clean_database)
    assert sorted(g for g, _ in recorded) == sorted(posed_grasp_ids(clean_database, object_id))
    assert recorded and {s for _, s in recorded} == {"simulation"}
