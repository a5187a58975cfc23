"""kill -9 of a real `gtp serve` while it holds the write lock of an upload: afterwards the database holds
only whole objects (every part with all its grasps), and a restarted server stores the upload again."""

from __future__ import annotations

import sqlite3
import threading
import time

import httpx
from hostile_inputs import export
from sample_meshes import dumbbell
from serve_process import ServeProcess


def _kill_inside_the_write(db_path: str, server: ServeProcess, timeout_s: float = 60.0) -> bool:
    """Poll the SQLite write lock; kill -9 the server the moment it is taken. True when it was."""
    probe = sqlite3.connect(db_path, timeout=0, isolation_level=None)
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline and server.process.poll() is None:
            try:
                probe.execute("BEGIN IMMEDIATE")
                probe.execute("ROLLBACK")
            except sqlite3.OperationalError as error:
                if "locked" in str(error):
                    server.kill()
                    return True
                raise
            time.sleep(0.0005)
    finally:
        probe.close()
    return False


def _partial_rows(db_path: str) -> tuple[list, list]:
    with sqlite3.connect(db_path) as db:
        short_parts = db.execute(
            "SELECT p.id, p.n_grasps, count(g.id) FROM parts p LEFT JOIN grasps g ON g.part_id = p.id "
            "GROUP BY p.id HAVING count(g.id) != p.n_grasps"
        ).fetchall()
        empty_objects = db.execute(
            "SELECT o.id FROM objects o WHERE NOT EXISTS (SELECT 1 FROM parts p WHERE p.object_id = o.id)"
        ).fetchall()
    return short_parts, empty_objects


def test_kill_9_during_a_write_leaves_no_partial_object(tmp_path) -> None:
    db_path = str(tmp_path / "gtp.db")
    env = {"GTP_DATABASE_URL": f"sqlite:///{db_path}"}
    data = export(dumbbell(), "stl")
    form = {"name": "dumbbell", "grasps_per_part": "1024"}
    server = ServeProcess(env, tmp_path / "serve.log")
    try:
        outcome: list[object] = []

        def upload() -> None:
            try:
                outcome.append(
                    httpx.post(server.url + "/parts", files={"mesh": ("d.stl", data)}, data=form, timeout=120)
                )
            except httpx.HTTPError as error:
                outcome.append(error)

        thread = threading.Thread(target=upload)
        thread.start()
        killed_in_write = _kill_inside_the_write(db_path, server)
        thread.join(30)
    finally:
        server.stop()
    assert killed_in_write, f"the server never took the write lock: {outcome}"
    assert outcome and isinstance(outcome[0], httpx.HTTPError), "the upload was cut off by the kill"
    assert _partial_rows(db_path) == ([], [])

    server = ServeProcess(env, tmp_path / "serve.log")
    try:
        again = httpx.post(server.url + "/parts", files={"mesh": ("d.stl", data)}, data=form, timeout=120)
        assert again.status_code == 201, again.text  # nothing of the killed upload was kept
        stored = again.json()
        assert all(p["n_grasps"] > 0 for p in stored["parts"])
        assert httpx.get(server.url + "/health").json()["objects"] == 1
    finally:
        server.stop()
    assert _partial_rows(db_path) == ([], [])
