"""Throughput of scaling out: `gtp serve --workers 1` vs `2`, and queued ingest with 1 vs 2 `gtp worker`s.

1. POST /transfer of a mid-size mesh (default: a perturbed 8k-face capsule; --mesh FILE for another)
   against the demo catalog, from --clients concurrent clients (default 4), --requests in all (default
   16), against a real `gtp serve --workers N` for N = 1 and 2 on one SQLite file: requests/s, their
   ratio, p50 latency, and each server process's RSS at rest (after warm-up) and at its peak.
2. Ingest of --objects small distinct meshes (default 100: perturbed boxes, capsules, cylinders and
   ellipsoids generated in code) queued as jobs through the machine's Redis, run by 1 and then 2
   `gtp worker --concurrency 1` processes, each on a fresh SQLite file: objects/s and the ratio.

    .venv/bin/python bench/bench_throughput.py [--requests 16] [--objects 100] [--broker redis://...]

Both figures are ratios taken in one run on a shared 2-core machine: the load is printed at start and
end; read them as ratios, not as absolute speeds.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from _common import REPO, header, load_line, table

sys.path.insert(0, str(REPO / "tests" / "service"))

MB = 1 << 20


class PeakRss:
    """Polls the RSS of a process's server children (uvicorn workers) every few ms: rest and peak each."""

    def __init__(self, pid: int, every_s: float = 0.01) -> None:
        import psutil

        self.root = psutil.Process(pid)
        self.peak: dict[int, int] = {}
        self.rest: dict[int, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, args=(every_s,), daemon=True)

    def processes(self) -> list:
        import psutil

        kids = [
            p for p in self.root.children(recursive=True) if "resource_tracker" not in " ".join(p.cmdline())
        ]
        alive = [p for p in kids if p.status() != psutil.STATUS_ZOMBIE]
        return alive or [self.root]  # one worker: uvicorn serves in the main process

    def cpu_s(self) -> float:
        """CPU seconds (user + system) the server processes have used so far."""
        return sum(sum(p.cpu_times()[:2]) for p in self.processes())

    def start(self) -> None:
        self.cpu_at_start = self.cpu_s()
        self.rest = {p.pid: int(p.memory_info().rss) for p in self.processes()}
        self.peak = dict(self.rest)
        self._thread.start()

    def _poll(self, every_s: float) -> None:
        while not self._stop.is_set():
            for p in self.processes():
                try:
                    self.peak[p.pid] = max(self.peak.get(p.pid, 0), int(p.memory_info().rss))
                except Exception:
                    continue
            time.sleep(every_s)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def mid_mesh_bytes(path: Path | None) -> tuple[str, bytes]:
    import numpy as np
    import trimesh

    from service.app.usecases import export_ply

    if path is not None:
        return path.name, path.read_bytes()
    mesh = trimesh.creation.capsule(height=0.12, radius=0.02, count=[64, 64])
    mesh.vertices += np.random.default_rng(7).normal(scale=1e-4, size=mesh.vertices.shape)
    return "capsule8k.ply", export_ply(mesh)


def small_meshes(n: int, seed: int = 0) -> list[bytes]:
    """n distinct small meshes (a few hundred faces): perturbed catalog-like primitives."""
    import numpy as np
    import trimesh

    from service.app.usecases import export_ply

    rng = np.random.default_rng(seed)
    makers = [
        lambda s: trimesh.creation.box(extents=0.03 + 0.05 * s),
        lambda s: trimesh.creation.capsule(
            height=0.05 + 0.08 * s[0], radius=0.01 + 0.02 * s[1], count=[16, 16]
        ),
        lambda s: trimesh.creation.cylinder(radius=0.01 + 0.03 * s[0], height=0.04 + 0.1 * s[1], sections=32),
        lambda s: trimesh.creation.icosphere(subdivisions=2, radius=0.03).apply_scale(0.6 + s),
    ]
    meshes = []
    for i in range(n):
        mesh = makers[i % len(makers)](rng.random(3))
        mesh.vertices += rng.normal(scale=2e-4, size=mesh.vertices.shape)
        meshes.append(export_ply(mesh))
    return meshes


def _measure(base: str, pid: int, name: str, data: bytes, args: argparse.Namespace) -> tuple:
    """(requests/s, p50 seconds, PeakRss) of args.requests transfers from args.clients clients."""
    import httpx

    def transfer(_: int) -> float:
        start = time.perf_counter()
        form = {"max_grasps": "50"}
        r = httpx.post(base + "/transfer", files={"mesh": (name, data)}, data=form, timeout=300)
        r.raise_for_status()
        return time.perf_counter() - start

    with ThreadPoolExecutor(args.clients) as pool:
        list(pool.map(transfer, range(args.clients)))  # warm-up: every process loads its index
        rss = PeakRss(pid)
        rss.start()
        start = time.perf_counter()
        latencies = list(pool.map(transfer, range(args.requests)))
        elapsed = time.perf_counter() - start
        rss.cpu_used = rss.cpu_s() - rss.cpu_at_start
        rss.stop()
    rss.cores = rss.cpu_used / elapsed
    return args.requests / elapsed, statistics.median(latencies), rss


# ---- 1. serving -----------------------------------------------------------------------------------
def bench_serving(folder: str, name: str, data: bytes, args: argparse.Namespace) -> list[list[str]]:
    from serve_process import ServeProcess

    from service.app.usecases import Service, load_demo
    from service.settings import Settings
    from service.store.migrate import upgrade

    url = f"sqlite:///{folder}/serve.db"
    upgrade(url)
    service = Service.from_settings(Settings(database_url=url))
    load_demo(service)
    service.close()

    rows = []
    for workers in (1, 2):
        # The kernel hands connections to the processes unevenly: a queue per process as deep as the
        # clients, so none is refused with 503 and only the computing is compared.
        env = {"GTP_DATABASE_URL": url, "GTP_MAX_QUEUE": str(args.clients)}
        server = ServeProcess(env, Path(folder) / "serve.log", workers=workers)
        try:
            rate, p50, rss = _measure(server.url, server.pid, name, data, args)
        finally:
            server.stop()
        rest = "/".join(f"{v / MB:.0f}" for v in rss.rest.values())
        peak = "/".join(f"{v / MB:.0f}" for v in rss.peak.values())
        cpu = f"{rss.cpu_used / args.requests:.2f}"
        rows.append([f"{workers}", f"{rate:.2f}", f"{p50:.2f}", cpu, f"{rss.cores:.2f}", rest, peak])
    ratio = float(rows[1][1]) / float(rows[0][1])
    for row in rows:
        row.insert(2, f"{float(row[1]) / float(rows[0][1]):.2f}")
    print(f"transfer throughput, 2 vs 1 workers: {ratio:.2f}x")
    return rows


# ---- 2. queued ingest -----------------------------------------------------------------------------
def bench_ingest(folder: str, meshes: list[bytes], args: argparse.Namespace) -> list[list[str]]:
    from worker_process import WorkerProcess

    from service.app.store_jobs import follow_jobs, submit_store
    from service.app.usecases import Service
    from service.infra.queue import JobQueue
    from service.settings import Settings
    from service.store.migrate import upgrade

    rows = []
    for n_workers in (1, 2):
        url = f"sqlite:///{folder}/ingest{n_workers}.db"
        upgrade(url)
        env = {
            "GTP_DATABASE_URL": url,
            "GTP_BROKER_URL": args.broker,
            "GTP_QUEUE_NAME": f"bench-{uuid.uuid4().hex[:8]}",
        }
        settings = Settings(database_url=url, broker_url=args.broker, queue_name=env["GTP_QUEUE_NAME"])
        workers = [WorkerProcess(env, Path(folder) / f"worker{i}.log") for i in range(n_workers)]
        service = Service.from_settings(settings)
        params = {"grasps_per_part": args.grasps_per_part, "mu": 0.5, "gripper": None, "gripper_width": None}
        try:
            start = time.perf_counter()
            sender = JobQueue(settings)
            ids = []
            for i, data in enumerate(meshes):
                sub = submit_store(service, sender, data, "ply", name=f"m{i}", category=None, params=params)
                assert sub.job is not None
                ids.append(sub.job.id)
            rows_ = follow_jobs(service, ids, lambda _rows: None, poll_s=0.1)
            elapsed = time.perf_counter() - start
        finally:
            service.close()
            for w in workers:
                w.stop()
        done = sum(r.state == "done" for r in rows_)
        rows.append([f"{n_workers}", f"{done}/{len(meshes)}", f"{elapsed:.1f}", f"{done / elapsed:.2f}"])
    for row in rows:
        row.append(f"{float(row[3]) / float(rows[0][3]):.2f}")
    print(f"ingest throughput, 2 vs 1 queue workers: {rows[1][-1]}x")
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--mesh", type=Path, default=None, help="mesh to transfer (default: generated)")
    parser.add_argument("--clients", type=int, default=4)
    parser.add_argument("--requests", type=int, default=16)
    parser.add_argument("--objects", type=int, default=100)
    parser.add_argument("--grasps-per-part", type=int, default=16)
    parser.add_argument("--broker", default=os.environ.get("GTP_BROKER_URL", "redis://127.0.0.1:6379/14"))
    parser.add_argument("--skip-serving", action="store_true")
    parser.add_argument("--skip-ingest", action="store_true")
    args = parser.parse_args()
    header("throughput: serve workers and queue workers")
    with tempfile.TemporaryDirectory() as folder:
        if not args.skip_serving:
            name, data = mid_mesh_bytes(args.mesh)
            print(f"POST /transfer of {name} ({len(data)} bytes), {args.clients} clients, ", end="")
            print(f"{args.requests} requests")
            rows = bench_serving(folder, name, data, args)
            head = ["serve --workers", "req/s", "ratio", "p50 s", "CPU s/req", "cores used"]
            table(rows, [*head, "RSS at rest MB", "RSS peak MB"])
        if not args.skip_ingest:
            print(f"\ningest of {args.objects} small meshes through the queue ", end="")
            print(f"({args.grasps_per_part} grasps/part)")
            rows = bench_ingest(folder, small_meshes(args.objects), args)
            table(rows, ["queue workers", "done", "seconds", "objects/s", "ratio"])
    print(load_line("load at end"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
