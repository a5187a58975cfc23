"""`gtp serve --workers 2`: two uvicorn worker processes, each built by the app factory, both serving."""

from __future__ import annotations

import httpx
import psutil
from serve_process import ServeProcess


def test_serve_with_two_workers_runs_two_serving_processes(tmp_path, clean_database: str) -> None:
    server = ServeProcess({"GTP_DATABASE_URL": clean_database}, tmp_path / "serve.log", workers=2)
    try:
        answers = [httpx.get(server.url + "/health", timeout=10) for _ in range(8)]
        children = psutil.Process(server.pid).children(recursive=True)
        servers = [c for c in children if c.status() != psutil.STATUS_ZOMBIE and _is_worker(c)]
    finally:
        server.stop()
    assert all(a.status_code == 200 and a.json()["status"] == "ok" for a in answers)
    assert len(servers) == 2, [c.cmdline() for c in children]


def _is_worker(process: psutil.Process) -> bool:
    """A uvicorn worker: a spawned multiprocessing child (the resource tracker is not one)."""
    line = " ".join(process.cmdline())
    return "multiprocessing" in line and "resource_tracker" not in line
