"""gtp.client against a real server (uvicorn in a thread), and `gtp transfer|segment|grasps --url`."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import sample_meshes as sm
from browser import serving

from gtp.client import Client, GtpError, GtpWarning, ObjectDetail, Transfer
from gtp.superquadric import Superquadric
from service.api.application import create_app
from service.cli import main
from service.settings import Settings


@pytest.fixture()
def server(clean_database):  # type: ignore[no-untyped-def]
    app = create_app(Settings(database_url=clean_database, api_key="sekrit"))
    with serving(app) as base:
        yield base
    app.state.service.close()


def test_importing_gtp_does_not_import_httpx() -> None:
    code = "import sys, gtp, gtp.superquadric; print('httpx' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_client_stores_reads_and_transfers_with_typed_results(server, tmp_path) -> None:
    mesh = tmp_path / "dumbbell.stl"
    mesh.write_bytes(sm.export(sm.dumbbell(), "stl"))
    with Client(server, api_key="sekrit") as gtp:
        assert gtp.health().status == "ok"
        stored = gtp.upload(mesh, "dumbbell", category="test", grasps_per_part=4)
        assert isinstance(stored, ObjectDetail) and not stored.stored_before
        again = gtp.upload(mesh.read_bytes(), "other name", filename="again.stl", grasps_per_part=4)
        assert again.stored_before and again.object.id == stored.object.id and again.object.name == "dumbbell"
        assert [o.id for o in gtp.iter_objects(page=1)] == [stored.object.id]
        detail = gtp.object(stored.object.id)
        assert isinstance(detail.parts[0].superquadric, Superquadric)
        part = gtp.part(detail.parts[0].id)
        assert part.grasps and part.grasps[0].contacts.shape == (2, 3) and part.grasps[0].id is not None

        query = sm.export(sm.capsule(), "stl")
        result = gtp.transfer(query, filename="q.stl", max_grasps=5, method="paper")
        assert isinstance(result, Transfer) and len(result.grasps) <= 5
        assert all(g.origin in ("transferred", "planned") for g in result.grasps)
        transferred = [g for g in result.grasps if g.origin == "transferred"]
        assert all(g.source_part_id is not None for g in transferred)
        assert result.parts[0].matches and result.parts[0].matches[0].object_name == "dumbbell"

        segmentation = gtp.segment(query, filename="q.stl")
        assert segmentation.labels.dtype == np.int64 and segmentation.parts
        plan = gtp.grasps(query, filename="q.stl", n=3)
        assert len(plan.grasps) <= 3 and plan.stats.attempted >= plan.stats.valid


def test_client_gives_the_servers_warnings_on_a_millimetre_mesh(server) -> None:
    millimetres = sm.export(sm.capsule().apply_scale(1000.0), "stl")
    with Client(server, api_key="sekrit") as gtp:
        with pytest.warns(GtpWarning, match="millimetres") as issued:
            stored = gtp.upload(millimetres, "capsule in mm", filename="mm.stl", grasps_per_part=2)
        assert len(stored.warnings) == 1 and "Scale it by 0.001" in stored.warnings[0]
        with pytest.warns(GtpWarning, match="millimetres") as issued_too:
            result = gtp.transfer(millimetres, filename="mm.stl", max_grasps=5)
        assert result.warnings == tuple(result.raw["warnings"]) and len(result.warnings) == 1
    # Issued where the script called the client, so Python's warning line points at the user's code.
    assert {w.filename for w in [*issued, *issued_too]} == {__file__}
    with Client(server, api_key="sekrit") as gtp:
        assert gtp.transfer(sm.export(sm.capsule(), "stl"), filename="m.stl", max_grasps=2).warnings == ()


def test_client_exports_a_stored_objects_grasps_in_each_format(server) -> None:
    with Client(server, api_key="sekrit") as gtp:
        stored = gtp.upload(sm.export(sm.capsule(), "stl"), "capsule", filename="c.stl", gripper="franka")
        object_id = stored.object.id
        grasps = gtp.export_grasps(object_id)["grasps"]
        rows = gtp.export_grasps(object_id, "graspnet")
        assert rows.dtype == np.float32 and rows.shape == (len(grasps), 17)
        moveit = gtp.export_grasps(object_id, "moveit", frame_id="capsule", joint_prefix="panda_")
        assert [m["id"] for m in moveit] == [str(g["id"]) for g in grasps]
        assert moveit[0]["grasp_pose"]["header"]["frame_id"] == "capsule"
        assert moveit[0]["grasp_posture"]["joint_names"] == ["panda_finger_joint1", "panda_finger_joint2"]
        assert gtp.export_grasps(object_id, "acronym").startswith(b"\x89HDF")
        assert len(gtp.export_grasps(object_id, "graspnet", gripper="robotiq-2f85")) == 0
        with pytest.raises(GtpError) as error:
            gtp.export_grasps(object_id, "obj")
        assert error.value.status == 422


def test_client_raises_the_servers_problem(server) -> None:
    with Client(server) as gtp:
        with pytest.raises(GtpError) as missing:
            gtp.object(999999)
        assert missing.value.status == 404 and "GET /objects" in missing.value.detail
        with pytest.raises(GtpError) as unkeyed:
            gtp.upload(sm.export(sm.capsule(), "stl"), "x", filename="x.stl")
        assert unkeyed.value.status == 401
        with pytest.raises(GtpError) as format_:
            gtp.segment(b"hello", filename="hello.txt")
        assert format_.value.status == 415


def test_client_stores_a_urdf_hand_and_plans_with_it(server) -> None:
    from test_api_grippers import archive, spec

    with Client(server, api_key="sekrit") as gtp:
        stored = gtp.add_gripper(archive(), json.loads(spec()))
        assert stored["name"] == "boxhand" and stored["max_opening"] == pytest.approx(0.08, abs=1e-6)
        assert "boxhand" in {g["name"] for g in gtp.grippers()}
        plan = gtp.grasps(sm.export(sm.box(), "stl"), n=8, gripper="boxhand", filename="box.stl")
        assert plan.grasps and all(g.width <= 0.08 + 1e-6 for g in plan.grasps)
        with pytest.raises(GtpError) as taken:
            gtp.add_gripper(archive(), json.loads(spec()))
        assert taken.value.status == 409
        gtp.delete_gripper("boxhand")
        assert "boxhand" not in {g["name"] for g in gtp.grippers()}


def test_client_says_when_no_server_answers() -> None:
    with Client("http://127.0.0.1:9", timeout=2) as gtp, pytest.raises(GtpError) as error:
        gtp.health()
    assert error.value.status == 0 and "gtp serve" in error.value.detail


def test_cli_talks_to_a_running_server_with_url(server, monkeypatch, tmp_path, capsys) -> None:
    monkeypatch.chdir(tmp_path)  # no database here: --url must not need one
    monkeypatch.delenv("GTP_DATABASE_URL", raising=False)
    path = tmp_path / "q.stl"
    path.write_bytes(sm.export(sm.capsule(), "stl"))
    assert main(["transfer", str(path), "--url", server, "--max-grasps", "3", "--compact"]) == 0
    assert len(json.loads(capsys.readouterr().out)["grasps"]) <= 3
    assert main(["segment", str(path), "--url", server, "--compact"]) == 0
    assert "labels" in json.loads(capsys.readouterr().out)
    assert main(["grasps", str(path), "--url", server, "--n", "2", "--compact"]) == 0
    assert len(json.loads(capsys.readouterr().out)["grasps"]) <= 2
    assert not (tmp_path / "gtp.db").exists()

    (tmp_path / "bad.stl").write_bytes(b"")
    assert main(["transfer", str(tmp_path / "bad.stl"), "--url", server]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: the server at") and "empty" in err and "Traceback" not in err
    assert main(["segment", str(path), "--url", "http://127.0.0.1:9"]) == 2
    assert "no gtp server answered" in capsys.readouterr().err


def test_the_readme_client_example_runs(server, tmp_path) -> None:
    (tmp_path / "mug.stl").write_bytes(sm.export(sm.capsule(), "stl"))
    code = textwrap.dedent(
        f"""
        from gtp.client import Client
        with Client({server!r}) as gtp:
            print(gtp.health())
            result = gtp.transfer("mug.stl", max_grasps=20)
            print(len(result.grasps), result.grasps[0].origin if result.grasps else None)
        """
    )
    run = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "Health(status='ok'" in run.stdout
