"""Failures of the gtp command line are one line with the fix, never a traceback (issue 12, item 4)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import sample_meshes as sm

from service.cli import main


@pytest.fixture()
def env(monkeypatch, clean_database):
    monkeypatch.setenv("GTP_DATABASE_URL", clean_database)
    monkeypatch.setenv("GTP_GRASPS_PER_PART", "2")
    return clean_database


def _one_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("command", ["transfer", "segment", "grasps"])
def test_a_missing_mesh_file_is_one_line(env, command, tmp_path, capsys) -> None:
    assert main([command, str(tmp_path / "nothere.stl")]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "nothere.stl" in line and "there is no file" in line


def test_the_installed_command_prints_no_traceback(tmp_path) -> None:
    run = subprocess.run(
        [sys.executable, "-m", "service.cli", "transfer", "nothere.stl"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env={**os.environ, "GTP_DATABASE_URL": f"sqlite:///{tmp_path / 'gtp.db'}"},
    )
    assert run.returncode == 2
    _one_error_line(run.stderr)


def test_transfer_away_from_the_database_says_where_it_looked_and_creates_nothing(
    monkeypatch, tmp_path, capsys
) -> None:
    monkeypatch.delenv("GTP_DATABASE_URL", raising=False)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "query.stl").write_bytes(sm.export(sm.capsule(), "stl"))
    assert main(["transfer", "query.stl"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert str(tmp_path / "gtp.db") in line and "--url" in line and "GTP_DATABASE_URL" in line
    assert not (tmp_path / "gtp.db").exists()


def test_transfer_on_an_unmigrated_database_says_to_migrate(monkeypatch, tmp_path, capsys) -> None:
    (tmp_path / "gtp.db").write_bytes(b"")  # an empty SQLite file: no tables
    monkeypatch.setenv("GTP_DATABASE_URL", f"sqlite:///{tmp_path / 'gtp.db'}")
    (tmp_path / "query.stl").write_bytes(sm.export(sm.capsule(), "stl"))
    assert main(["transfer", str(tmp_path / "query.stl")]) == 2
    assert "gtp db upgrade" in _one_error_line(capsys.readouterr().err)


def test_ingest_creates_and_migrates_a_new_database(monkeypatch, tmp_path, capsys) -> None:
    database = tmp_path / "new" / "gtp.db"
    database.parent.mkdir()
    monkeypatch.setenv("GTP_DATABASE_URL", f"sqlite:///{database}")
    monkeypatch.setenv("GTP_GRASPS_PER_PART", "2")
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    (meshes / "capsule.stl").write_bytes(sm.export(sm.capsule(), "stl"))
    assert main(["ingest", str(meshes), "--no-progress"]) == 0
    out = capsys.readouterr()
    assert f"created and migrated a new database at {database}" in out.err
    assert "1 stored" in out.out
    assert "ingest:" not in out.err and "mesh/s" not in out.err  # --no-progress: no bar


def test_demo_migrates_an_unmigrated_database_first(monkeypatch, tmp_path, capsys) -> None:
    import service.app.usecases

    (tmp_path / "gtp.db").write_bytes(b"")
    monkeypatch.setenv("GTP_DATABASE_URL", f"sqlite:///{tmp_path / 'gtp.db'}")
    seen = []
    monkeypatch.setattr(service.app.usecases, "load_demo", lambda svc, gripper=None: seen.append(svc) or [])
    assert main(["demo"]) == 0
    assert "applied pending migrations" in capsys.readouterr().err
    assert len(seen) == 1
    from service.store import Database, repositories

    db = Database(f"sqlite:///{tmp_path / 'gtp.db'}")
    with db.read() as session:
        assert repositories.count_rows(session) == (0, 0)
    db.dispose()


def test_a_database_url_that_is_no_url_is_one_line(monkeypatch, tmp_path, capsys) -> None:
    monkeypatch.setenv("GTP_DATABASE_URL", "")
    (tmp_path / "query.stl").write_bytes(sm.export(sm.capsule(), "stl"))
    assert main(["transfer", str(tmp_path / "query.stl")]) == 2
    assert "GTP_DATABASE_URL" in _one_error_line(capsys.readouterr().err)


def test_a_bad_setting_is_one_line_naming_the_variable(env, monkeypatch, tmp_path, capsys) -> None:
    monkeypatch.setenv("GTP_MAX_FACES", "abc")
    (tmp_path / "query.stl").write_bytes(sm.export(sm.capsule(), "stl"))
    assert main(["segment", str(tmp_path / "query.stl")]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "GTP_MAX_FACES='abc'" in line


@pytest.mark.parametrize(
    ("argv", "shown"),
    [
        # main made --gripper-width default None (the preset's opening); another default stands in.
        (["transfer", "--help"], "(default: 100)"),
        (["serve", "--help"], "(default: 8000)"),
        (["ingest", "--help"], "--no-progress"),
        (["grasps", "--help"], "(default: 64)"),
    ],
)
def test_help_shows_the_defaults(argv, shown, capsys) -> None:
    with pytest.raises(SystemExit):
        main(argv)
    assert shown in capsys.readouterr().out


def test_local_segment_and_grasps_print_the_api_json(env, tmp_path, capsys) -> None:
    import json

    path = tmp_path / "q.stl"
    path.write_bytes(sm.export(sm.capsule(), "stl"))
    assert main(["segment", str(path), "--compact"]) == 0
    assert {"parts", "labels", "watertight"} <= set(json.loads(capsys.readouterr().out))
    assert main(["grasps", str(path), "--n", "4", "--compact"]) == 0
    assert len(json.loads(capsys.readouterr().out)["grasps"]) <= 4
