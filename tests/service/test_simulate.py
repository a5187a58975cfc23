"""Simulated trials of stored grasps: `gtp simulate` and GTP_SIMULATE record one outcome per trial."""

from __future__ import annotations

import pytest
import sample_meshes as sm
import sqlalchemy as sa

from service.app.usecases import Service, read_mesh, store_object
from service.cli import main
from service.settings import Settings
from service.store.models import OutcomeRow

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


def outcome_counts(url: str) -> dict[int, tuple[int, int]]:
    """(trials, successes) per grasp id."""
    counts: dict[int, tuple[int, int]] = {}
    engine = sa.create_engine(url)
    with engine.connect() as connection:
        for grasp_id, success in connection.execute(sa.select(OutcomeRow.grasp_id, OutcomeRow.success)):
            trials, held = counts.get(int(grasp_id), (0, 0))
            counts[int(grasp_id)] = (trials + 1, held + int(success))
    engine.dispose()
    return counts


NOISE = ["--pose-noise-mm", "8", "--pose-noise-deg", "8"]


def test_gtp_simulate_trials_records_k_outcomes_per_grasp_and_repeats_for_a_seed(
    clean_database, monkeypatch, capsys
) -> None:
    from service.app.simulate import simulate_object

    service = Service.from_settings(Settings(database_url=clean_database))
    object_id = store_box(service)
    service.close()
    monkeypatch.setenv("GTP_DATABASE_URL", clean_database)
    assert main(["simulate", str(object_id), "--trials", "3", *NOISE, "--no-progress"]) == 0
    out = capsys.readouterr().out
    first = outcome_counts(clean_database)
    ids = posed_grasp_ids(clean_database, object_id)
    assert set(first) == ids and {n for n, _ in first.values()} == {3}
    assert f"of {3 * len(ids)} trials held ({len(ids)} grasps x 3" in out
    # The same database state, seed and test give the same outcomes, trial by trial.
    with sa.create_engine(clean_database).begin() as connection:
        connection.execute(sa.delete(OutcomeRow))
    service = Service.from_settings(Settings(database_url=clean_database))
    from gtp.simulation import ShakeTest

    test = ShakeTest(pose_noise_m=0.008, pose_noise_deg=8.0)
    summary = simulate_object(service, object_id, test=test, trials=3)
    assert outcome_counts(clean_database) == first
    assert summary.trials == 3 * summary.simulated and summary.passed == sum(s for _, s in first.values())
    # A second run adds its trials (fresh noise, counted on): 5 per grasp in all.
    more = simulate_object(service, object_id, test=test, trials=2)
    service.close()
    after = outcome_counts(clean_database)
    assert {n for n, _ in after.values()} == {5}
    assert sum(s for _, s in after.values()) == summary.passed + more.passed


def test_gtp_simulate_refuses_repeated_noiseless_trials(clean_database, monkeypatch, capsys) -> None:
    monkeypatch.setenv("GTP_DATABASE_URL", clean_database)
    assert main(["simulate", "--all", "--trials", "2", "--no-progress"]) == 2
    assert "deterministic" in capsys.readouterr().err
    assert main(["simulate", "--all", "--trials", "0", *NOISE, "--no-progress"]) == 2
    assert ">= 1" in capsys.readouterr().err
    assert outcomes(clean_database) == []


def test_gtp_simulate_trials_setting_at_ingest(clean_database) -> None:
    with pytest.raises(ValueError, match="NOISE"):
        Settings(database_url=clean_database, simulate=True, simulate_trials=2)
    settings = Settings(
        database_url=clean_database, simulate=True, simulate_trials=2, simulate_pose_noise_mm=5.0
    )
    service = Service.from_settings(settings)
    object_id = store_box(service)
    service.close()
    counts = outcome_counts(clean_database)
    assert set(counts) == posed_grasp_ids(clean_database, object_id)
    assert {n for n, _ in counts.values()} == {2}
