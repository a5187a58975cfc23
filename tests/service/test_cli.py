"""The gtp command line, run in-process against the test database."""

from __future__ import annotations

import json

import pytest
import sample_meshes as sm

from service.cli import SUBCOMMANDS, build_parser, main


@pytest.fixture()
def env(monkeypatch, clean_database):
    monkeypatch.setenv("GTP_DATABASE_URL", clean_database)
    monkeypatch.setenv("GTP_GRASPS_PER_PART", "4")
    return clean_database


COMMANDS = [[], ["serve"], ["db"], ["db", "upgrade"], ["demo"], ["ingest"], ["transfer"]]


@pytest.mark.parametrize("argv", COMMANDS)
def test_every_command_has_help(argv, capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        main([*argv, "--help"])
    assert exit_.value.code == 0
    assert "usage: gtp" in capsys.readouterr().out


def test_commands_are_registered_from_one_list() -> None:
    parser = build_parser()
    choices = parser._subparsers._group_actions[0].choices  # type: ignore[union-attr]
    assert {"serve", "db", "demo", "ingest", "transfer"} <= set(choices)
    assert len(SUBCOMMANDS) == len(choices)


def test_db_upgrade_is_idempotent(env, capsys) -> None:
    assert main(["db", "upgrade"]) == 0
    assert main(["db", "upgrade"]) == 0
    assert "up to date" in capsys.readouterr().err


def test_ingest_stores_a_folder_and_skips_what_is_stored(env, tmp_path, capsys) -> None:
    (tmp_path / "capsule.stl").write_bytes(sm.export(sm.capsule(), "stl"))
    (tmp_path / "box.ply").write_bytes(sm.export(sm.box(), "ply"))
    (tmp_path / "broken.stl").write_bytes(sm.truncated_stl())
    (tmp_path / "notes.txt").write_text("not a mesh")
    assert main(["ingest", str(tmp_path), "--category", "test"]) == 1  # one file refused
    out = capsys.readouterr()
    assert "2 stored, 0 already stored, 1 refused, of 3 mesh files" in out.out
    assert "broken.stl" in out.err and "truncated" in out.err
    (tmp_path / "broken.stl").unlink()
    assert main(["ingest", str(tmp_path)]) == 0
    assert "0 stored, 2 already stored, 0 refused, of 2 mesh files" in capsys.readouterr().out


def test_ingest_of_a_missing_folder_fails(env, tmp_path, capsys) -> None:
    assert main(["ingest", str(tmp_path / "nowhere")]) == 2
    assert "not a folder" in capsys.readouterr().err


def test_transfer_prints_the_result(env, tmp_path, capsys) -> None:
    path = tmp_path / "query.stl"
    path.write_bytes(sm.export(sm.capsule(), "stl"))
    assert main(["transfer", str(path), "--max-grasps", "5", "--compact"]) == 0
    out = capsys.readouterr()
    body = json.loads(out.out)
    assert {"parts", "grasps", "stats"} <= set(body)
    assert len(body["grasps"]) <= 5
    assert "grasps" in out.err


def test_transfer_of_a_bad_file_says_why(env, tmp_path, capsys) -> None:
    path = tmp_path / "query.stl"
    path.write_bytes(b"")
    assert main(["transfer", str(path)]) == 2
    assert "empty" in capsys.readouterr().err


def test_demo_stores_the_catalog_once(env, capsys) -> None:
    assert main(["demo"]) == 0
    first = capsys.readouterr().out.splitlines()
    assert len(first) == 7 and all(line.strip().startswith("stored") for line in first)
    assert main(["demo"]) == 0
    second = capsys.readouterr().out.splitlines()
    assert len(second) == 7 and all("already stored" in line for line in second)


def test_serve_migrates_and_warns_without_a_key(env, monkeypatch, capsys) -> None:
    import uvicorn

    served = {}
    monkeypatch.setattr(uvicorn, "run", lambda app, **kw: served.update(app=app, **kw))
    assert main(["serve", "--port", "8123"]) == 0
    err = capsys.readouterr().err
    assert "WARNING: GTP_API_KEY is not set" in err
    assert served["port"] == 8123 and served["host"] == "127.0.0.1"

    monkeypatch.setenv("GTP_API_KEY", "k")
    assert main(["serve"]) == 0
    assert "GTP_API_KEY is not set" not in capsys.readouterr().err
