"""The job queue against the machine's real Redis and real `gtp worker` subprocesses, on the test
database (SQLite file or Postgres): async POST /parts -> 202 -> done; one job and one object for the same
bytes; a bad mesh fails with its problem; a worker killed mid-job hands the job on and it is stored once.

Redis: GTP_TEST_BROKER_URL (default redis://127.0.0.1:6379/15); the tests skip, saying so, when it does
not answer. Each run uses its own queue name, so runs sharing the Redis never take each other's jobs.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import pytest
import sqlalchemy as sa
from sample_meshes import capsule, dumbbell, export
from worker_process import WorkerProcess

TEST_BROKER = "redis://127.0.0.1:6379/15"


@pytest.fixture(scope="module")
def broker_url() -> str:
    import os

    import redis

    url = os.environ.get("GTP_TEST_BROKER_URL", TEST_BROKER)
    try:
        redis.Redis.from_url(url, socket_connect_timeout=1).ping()
    except redis.RedisError as error:
        pytest.skip(
            f"Redis at {url} does not answer ({error}); start redis-server or set GTP_TEST_BROKER_URL"
        )
    return url


@pytest.fixture()
def queue_env(broker_url: str, clean_database: str) -> dict[str, str]:
    """The settings a server and its workers share: the test database, the broker, a queue of its own."""
    return {
        "GTP_DATABASE_URL": clean_database,
        "GTP_BROKER_URL": broker_url,
        "GTP_QUEUE_NAME": f"gtp-test-{uuid.uuid4().hex[:12]}",
    }


@pytest.fixture()
def queue_client(make_client: Callable, queue_env: dict[str, str]):
    return make_client(broker_url=queue_env["GTP_BROKER_URL"], queue_name=queue_env["GTP_QUEUE_NAME"])


@pytest.fixture()
def start_worker(queue_env: dict[str, str], tmp_path: Path) -> Iterator[Callable[..., WorkerProcess]]:
    started: list[WorkerProcess] = []

    def start(**env: str) -> WorkerProcess:
        worker = WorkerProcess({**queue_env, **env}, tmp_path / "worker.log")
        started.append(worker)
        return worker

    yield start
    for worker in started:
        worker.stop()


def _post_async(client, data: bytes, name: str, **form: str) -> httpx.Response:
    return client.post(
        "/parts?async=true", files={"mesh": (f"{name}.stl", data)}, data={"name": name, **form}
    )


def _wait_for(
    client, job_id: str, until: Callable[[dict], bool], timeout_s: float = 120.0, poll_s=0.2
) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = client.get(f"/jobs/{job_id}").json()
        if until(job):
            return job
        time.sleep(poll_s)
    raise AssertionError(f"job {job_id} never got there: {job}")


def _ended(job: dict) -> bool:
    return job["state"] in ("done", "failed")


def test_async_without_a_broker_says_the_queue_is_not_configured(client, capsule_stl: bytes) -> None:
    response = _post_async(client, capsule_stl, "capsule")
    assert response.status_code == 503
    assert response.headers["content-type"].startswith("application/problem+json")
    assert "GTP_BROKER_URL" in response.json()["detail"]
    assert client.get("/health").json()["objects"] == 0


def test_unknown_job_is_404(client) -> None:
    assert client.get("/jobs/0123456789abcdef0123456789abcdef").status_code == 404


def test_async_post_is_queued_then_stored_by_a_worker(queue_client, start_worker, capsule_stl) -> None:
    response = _post_async(queue_client, capsule_stl, "capsule", grasps_per_part="16", category="test")
    assert response.status_code == 202, response.text
    job = response.json()["job"]
    assert job["state"] == "queued" and job["message"] == "queued" and len(job["sha256"]) == 64
    assert response.headers["location"] == f"/jobs/{job['id']}"
    assert queue_client.get(f"/jobs/{job['id']}").json()["state"] == "queued"  # no worker yet
    start_worker()
    done = _wait_for(queue_client, job["id"], _ended)
    assert done["state"] == "done", done
    assert done["progress"] == 1.0 and done["problem"] is None and done["attempts"] == 1
    stored = queue_client.get(f"/objects/{done['result']['object_id']}").json()
    assert stored["name"] == "capsule" and stored["category"] == "test" and stored["parts"]


def test_a_job_reads_its_times_the_same_way_in_every_answer(queue_client, start_worker, capsule_stl) -> None:
    submitted = _post_async(queue_client, capsule_stl, "capsule", grasps_per_part="2").json()["job"]
    polled = queue_client.get(f"/jobs/{submitted['id']}").json()
    for job in (submitted, polled):
        assert job["created_at"].endswith("Z") and job["updated_at"].endswith("Z"), job
    assert polled["created_at"] == submitted["created_at"]
    start_worker()
    done = _wait_for(queue_client, submitted["id"], _ended)
    assert done["state"] == "done" and done["created_at"] == submitted["created_at"]
    # The same bytes again: 200 with the stored object, its time as GET /objects gives it.
    again = _post_async(queue_client, capsule_stl, "capsule", grasps_per_part="2")
    assert again.status_code == 200
    listed = queue_client.get("/objects").json()[0]["created_at"]
    assert again.json()["object"]["created_at"] == listed and listed.endswith("Z")


def test_a_running_job_shows_each_stage_on_get_jobs(queue_client, capsule_stl, monkeypatch) -> None:
    # Polling a worker from outside races it (a small job can end between two polls on a loaded machine),
    # so the job runs here, as a worker runs it, and GET /jobs is read right after each progress write.
    from service.app import store_jobs as jobs

    job = _post_async(queue_client, capsule_stl, "capsule", grasps_per_part="8").json()["job"]
    seen: list[tuple[str, str, float]] = []
    write_progress = jobs._report_progress

    def report_then_read(service, job_id):
        report = write_progress(service, job_id)

        def both(fraction: float, message: str) -> None:
            report(fraction, message)
            now = queue_client.get(f"/jobs/{job_id}").json()
            seen.append((now["state"], now["message"], now["progress"]))

        return both

    monkeypatch.setattr(jobs, "_report_progress", report_then_read)
    assert jobs.run_store_job(queue_client.app.state.service, job["id"]) == "done"
    assert [message for _, message, _ in seen] == ["reading", "segmenting", "planning", "storing"]
    assert all(state == "running" for state, _, _ in seen)
    progress = [p for _, _, p in seen]
    assert progress == sorted(progress) and 0 < progress[0] and progress[-1] < 1
    done = queue_client.get(f"/jobs/{job['id']}").json()
    assert (done["state"], done["message"], done["progress"]) == ("done", "done", 1.0)


def test_the_same_bytes_queued_twice_are_one_job_and_one_object(queue_client, start_worker) -> None:
    data = export(dumbbell(), "stl")
    first = _post_async(queue_client, data, "dumbbell", grasps_per_part="8")
    second = _post_async(queue_client, data, "dumbbell again", grasps_per_part="8")
    assert first.status_code == second.status_code == 202
    assert first.json()["job"]["id"] == second.json()["job"]["id"]
    start_worker()
    done = _wait_for(queue_client, first.json()["job"]["id"], _ended)
    assert done["state"] == "done", done
    third = _post_async(queue_client, data, "dumbbell a third time")
    assert third.status_code == 200, third.text  # stored: the object, and the job that stored it
    assert third.json()["object"]["id"] == done["result"]["object_id"]
    assert third.json()["job"]["id"] == done["id"]
    assert queue_client.get("/health").json()["objects"] == 1


def test_a_bad_mesh_fails_the_job_with_its_problem(queue_client, start_worker) -> None:
    files = {"mesh": ("nothing.stl", b"solid nothing\nendsolid nothing\n")}
    response = queue_client.post("/parts", files=files, data={"name": "nothing", "async": "true"})
    assert response.status_code == 202, response.text  # async as a form field
    start_worker()
    failed = _wait_for(queue_client, response.json()["job"]["id"], _ended)
    assert failed["state"] == "failed" and failed["result"] is None
    problem = failed["problem"]
    assert problem["status"] == 422 and problem["type"].endswith("/invalid-mesh"), problem
    assert "STL" in problem["detail"]
    assert queue_client.get("/health").json()["objects"] == 0


def test_a_worker_killed_mid_job_hands_it_on_and_it_is_stored_once(
    queue_client, start_worker, queue_env
) -> None:
    data = export(capsule(height=0.16, radius=0.03), "stl")
    # 1,024 grasps a part (the most allowed) keep the job planning for seconds: the kill lands inside it.
    first = start_worker(GTP_JOB_REDELIVERY_S="3")
    job = _post_async(queue_client, data, "long capsule", grasps_per_part="1024").json()["job"]
    running = _wait_for(queue_client, job["id"], lambda j: j["message"] == "planning", poll_s=0.02)
    first.kill()
    assert running["state"] == "running", running
    time.sleep(0.5)
    assert queue_client.get(f"/jobs/{job['id']}").json()["state"] == "running"  # nobody finished it
    assert queue_client.get("/health").json()["objects"] == 0  # killed while planning: nothing stored
    start_worker(GTP_JOB_REDELIVERY_S="3")
    done = _wait_for(queue_client, job["id"], _ended)
    assert done["state"] == "done", done
    assert done["attempts"] == 2  # delivered again after the kill, and run once more
    engine = sa.create_engine(queue_env["GTP_DATABASE_URL"])
    try:
        with engine.connect() as connection:
            n_objects = connection.execute(sa.text("SELECT count(*) FROM objects")).scalar()
            parts = connection.execute(sa.text("SELECT id, n_grasps FROM parts")).all()
            for part_id, n_grasps in parts:
                stored = connection.execute(
                    sa.text("SELECT coalesce(sum(n_grasps), 0) FROM grasp_blocks WHERE part_id = :p"),
                    {"p": part_id},
                ).scalar()
                assert stored == n_grasps  # every part whole
    finally:
        engine.dispose()
    assert n_objects == 1 and parts


def test_ingest_with_workers_queues_every_mesh_and_follows_them(
    queue_env, start_worker, tmp_path, monkeypatch, capsys
) -> None:
    from service.cli import main

    folder = tmp_path / "meshes"
    folder.mkdir()
    (folder / "capsule.stl").write_bytes(export(capsule(), "stl"))
    (folder / "dumbbell.stl").write_bytes(export(dumbbell(), "stl"))
    (folder / "broken.stl").write_bytes(b"solid broken\nendsolid broken\n")
    for name, value in {**queue_env, "GTP_GRASPS_PER_PART": "8"}.items():
        monkeypatch.setenv(name, value)
    start_worker()
    assert main(["ingest", str(folder), "--workers"]) == 1  # one mesh refused
    out = capsys.readouterr()
    assert "2 stored by workers, 0 already stored, 1 refused, of 3 mesh files" in out.out
    assert "failed broken" in out.err
    assert main(["ingest", str(folder), "--workers"]) == 1  # again: stored ones skipped, the bad one retried
    assert "0 stored by workers, 2 already stored, 1 refused" in capsys.readouterr().out
