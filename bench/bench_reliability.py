"""Reliability figures: write-lock time per grasp, memory per hostile request, 12 concurrent heavy transfers.

Sections (all by default, or pick with --only):
  lock     time the write transaction of one object with 2,048 grasps as POST /parts stores it (one packed
           block of grasps per part); SQLite, and GTP_DATABASE_URL if set
  hostile  every case of tests/service/hostile_inputs.py against a real `gtp serve`: status, seconds,
           peak RSS growth of the server (and of it with its helper processes) during each request, and
           its RSS after the answer against its warm rest (the RSS after one ordinary POST /grasps);
           the rest after one GET /health, the warm rest and the RSS after the last case
  load     12 concurrent POST /transfer of a ~160k-face capsule against a real `gtp serve` holding the
           demo catalog: statuses (200 or 503 expected, never 500 or a hang), latencies, peak server RSS

    .venv/bin/python bench/bench_reliability.py [--only lock,hostile,load] [--clients 12] [--faces 160000]
        [--hostile-timeout 20] [--cases NAME] [--rounds 1]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from _common import REPO, header, load_line, table

sys.path.insert(0, str(REPO / "tests" / "service"))

MB = 1024 * 1024


class PeakRss:
    """Polls the RSS of a process and, separately, of it with its child processes (the helper processes
    it parses and segments in) every few milliseconds; `peak` and `peak_tree` since the last reset."""

    def __init__(self, pid: int, every_s: float = 0.005) -> None:
        import psutil

        self.process = psutil.Process(pid)
        self.every_s = every_s
        self.peak, self.peak_tree = self.now()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)
        self._thread.start()

    def now(self) -> tuple[int, int]:
        """RSS of the process alone, and of it and its descendants."""
        import psutil

        own = int(self.process.memory_info().rss)
        tree = own
        for child in self.process.children(recursive=True):
            try:
                tree += int(child.memory_info().rss)
            except psutil.Error:
                pass
        return own, tree

    def reset(self) -> tuple[int, int]:
        self.peak, self.peak_tree = self.now()
        return self.peak, self.peak_tree

    def _poll(self) -> None:
        while not self._stop.is_set():
            try:
                own, tree = self.now()
            except Exception:
                return
            self.peak, self.peak_tree = max(self.peak, own), max(self.peak_tree, tree)
            time.sleep(self.every_s)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


# ---- lock ---------------------------------------------------------------------------------------
def _new_parts(n_parts: int, per_part: int):  # -> list[repositories.NewPart]
    import numpy as np

    from gtp.grasps import Grasps
    from gtp.superquadric import Superquadric
    from service.store import repositories

    rng = np.random.default_rng(0)
    sq = Superquadric(np.ones(2), np.full(3, 0.02), np.eye(3), np.zeros(3))
    return [
        repositories.NewPart(
            index=i,
            superquadric=sq,
            face_indices=np.arange(100),
            points=rng.random((512, 3)),
            occupancy=np.zeros(512, dtype=np.uint8),
            grasps=Grasps(
                rng.random((per_part, 2, 3)),
                rng.random((per_part, 2, 3)),
                rng.random(per_part),
                rng.integers(0, 100, (per_part, 2)),
            ),
        )
        for i in range(n_parts)
    ]


def bench_lock(url: str, n_parts: int = 8, per_part: int = 256, repeat: int = 3) -> list[str]:
    from service.store import Database, repositories
    from service.store.migrate import upgrade

    upgrade(url)
    db = Database(url)
    parts = _new_parts(n_parts, per_part)
    n = n_parts * per_part
    best = {"one block per part (now)": float("inf")}
    try:
        for r in range(repeat):
            for label in best:
                sha = f"bench-{label[:4]}-{r}-{time.time_ns()}"
                start = time.perf_counter()
                with db.write() as session:
                    repositories.insert_object(
                        session, name="b", category=None, sha256=sha, format="ply", n_faces=100,
                        watertight=True, parts=parts,
                    )  # fmt: skip
                best[label] = min(best[label], time.perf_counter() - start)
    finally:
        db.dispose()
    kind = url.split(":")[0].split("+")[0]
    return [[kind, label, f"{n}", f"{t * 1e3:.1f}", f"{t / n * 1e3:.3f}"] for label, t in best.items()]


# ---- a real server ------------------------------------------------------------------------------
def start_server(folder: str, **settings: str):  # -> serve_process.ServeProcess
    from serve_process import ServeProcess

    env = {"GTP_DATABASE_URL": os.environ.get("GTP_DATABASE_URL", f"sqlite:///{folder}/bench.db")}
    env.update({f"GTP_{k.upper()}": v for k, v in settings.items()})
    return ServeProcess(env, Path(folder) / "serve.log")


WARM_UP = "POST /grasps of a 12-face box (n=8)"


def warm_up(client) -> int | str:  # client: httpx.Client
    """One ordinary request before the cases: it loads what any server that has answered real work
    holds (the hand's sweep grid, compiled geometry, the query-mesh cache), so that the warm rest it
    leaves is what the cases' memory is measured against."""
    import httpx
    from hostile_inputs import box, export

    data = export(box(), "stl")
    for _ in range(3):  # a loaded machine can run the first request past its budget: 503, try again
        try:
            response = client.post("/grasps", files={"mesh": ("box.stl", data)}, data={"n": "8"})
        except httpx.HTTPError as error:
            return type(error).__name__
        if response.status_code != 503:
            break
        print(f"warm-up answered 503: {response.json().get('detail', '')[:200]}")
    return response.status_code


def bench_hostile(folder: str, timeout_s: float, only: str = "", rounds: int = 1) -> None:
    """Every hostile case against a real server (GTP_REQUEST_TIMEOUT_S=timeout_s): status, seconds, peak
    RSS growth of the server process and of it with its helper processes, and RSS once it answered.
    With rounds > 1 the cases run again on the same server (the table shows the first round; the
    statuses, times and peaks count every round) and the RSS 2 s after each round is printed."""
    import httpx
    from hostile_inputs import hostile_cases

    server = start_server(folder, request_timeout_s=str(timeout_s))
    rss = PeakRss(server.pid)
    rows, bad, late = [], [], []
    worst = worst_tree = 0
    try:
        with httpx.Client(base_url=server.url, timeout=timeout_s + 600) as client:
            client.get("/health")
            time.sleep(1.0)
            rest, rest_tree = rss.now()
            warm_status = warm_up(client)
            time.sleep(1.0)
            warm, warm_tree = rss.now()
            ends = []
            for round_ in range(rounds):
                for case in hostile_cases():
                    if only and only not in case.name:
                        continue
                    before, before_tree = rss.reset()
                    start = time.perf_counter()
                    try:
                        response = client.request(case.method, case.path, **case.request_kwargs())
                        status: int | str = response.status_code
                        kind = response.headers.get("content-type", "")
                        problem = kind.startswith("application/problem+json")
                    except httpx.HTTPError as error:
                        status, problem = type(error).__name__, False
                    seconds = time.perf_counter() - start
                    time.sleep(0.05)  # let the poller see the end of the request
                    growth, growth_tree = max(0, rss.peak - before), max(0, rss.peak_tree - before_tree)
                    worst, worst_tree = max(worst, growth), max(worst_tree, growth_tree)
                    after = rss.now()[0]
                    ok = isinstance(status, int) and (
                        status in (200, 201) or ((400 <= status < 500 or status == 503) and problem)
                    )
                    if not ok:
                        bad.append(f"{case.name}: {status}")
                    if seconds > timeout_s + 5:
                        late.append(f"{case.name}: {seconds:.1f} s")
                    if round_ == 0:
                        rows.append([case.name[:48], str(status), f"{seconds:.2f}", f"{growth / MB:.0f}",
                                     f"{growth_tree / MB:.0f}", f"{(after - warm) / MB:+.0f}"])  # fmt: skip
                time.sleep(2.0)
                ends.append(rss.now())
            end, end_tree = ends[-1]
            alive = client.get("/health").status_code == 200
    finally:
        rss.stop()
        server.stop()
    print(f"hostile cases: {len(rows)} x {rounds} round(s) (GTP_REQUEST_TIMEOUT_S={timeout_s:g})")
    print(f"answers >= 500 other than 503, or not a problem+json 4xx: {bad or 'none'}")
    print(f"answers later than the budget + 5 s: {late or 'none'}")
    print(
        f"largest peak RSS growth in one request: server {worst / MB:.0f} MB, server with its helper "
        f"processes {worst_tree / MB:.0f} MB"
    )
    print(
        f"RSS at rest before the cases: server {rest / MB:.0f} MB (with helpers {rest_tree / MB:.0f} MB) "
        f"after one GET /health; warm rest {warm / MB:.0f} MB (with helpers {warm_tree / MB:.0f} MB) after "
        f"one {WARM_UP} ({warm_status}), {(warm - rest) / MB:+.0f} MB of caches; 2 s after the last: "
        f"server {end / MB:.0f} MB (with helpers {end_tree / MB:.0f} MB); alive: {alive}"
    )
    print(
        f"RSS 2 s after the last case against rest: {(end - rest) / MB:+.0f} MB, against warm rest "
        f"{(end - warm) / MB:+.0f} MB (with helpers {(end_tree - rest_tree) / MB:+.0f} MB and "
        f"{(end_tree - warm_tree) / MB:+.0f} MB)"
    )
    if rounds > 1:
        after_rounds = ", ".join(f"{(own - warm) / MB:+.0f}" for own, _ in ends)
        print(f"RSS 2 s after each round against warm rest: {after_rounds} MB")
    rows.sort(key=lambda r: -max(float(r[3]), float(r[4]), float(r[2]) * 10))
    head = ["case (the 20 heaviest)", "status", "s", "growth MB", "w/ helpers MB", "after vs warm rest MB"]
    table(rows[:20], head)


def dense_capsule_ply(faces: int) -> bytes:
    import math

    import trimesh

    n = max(8, int(math.sqrt(faces / 2)))
    mesh = trimesh.creation.capsule(height=0.12, radius=0.03, count=[n, n])
    data = mesh.export(file_type="ply", encoding="binary")
    print(f"query mesh: capsule with {len(mesh.faces)} faces, {len(data) / MB:.1f} MB binary PLY")
    return data


def bench_load(folder: str, clients: int, faces: int, timeout_s: float) -> None:
    import subprocess

    import httpx

    env = {
        **os.environ,
        "GTP_DATABASE_URL": os.environ.get("GTP_DATABASE_URL", f"sqlite:///{folder}/bench.db"),
    }
    subprocess.run([sys.executable, "-m", "service.cli", "db", "upgrade"], env=env, check=True, cwd=REPO)
    subprocess.run([sys.executable, "-m", "service.cli", "demo"], env=env, check=True, cwd=REPO,
                   stdout=subprocess.DEVNULL)  # fmt: skip
    data = dense_capsule_ply(faces)
    server = start_server(folder, request_timeout_s=str(timeout_s))
    rss = PeakRss(server.pid)
    resting, resting_tree = rss.reset()
    results: list[tuple[int | str, float]] = []

    def one(_: int) -> tuple[int | str, float]:
        start = time.perf_counter()
        try:
            response = httpx.post(server.url + "/transfer", files={"mesh": ("dense.ply", data)},
                                  data={"max_grasps": "50"}, timeout=timeout_s + 120)  # fmt: skip
            status: int | str = response.status_code
        except httpx.HTTPError as error:
            status = type(error).__name__
        return status, time.perf_counter() - start

    try:
        workers = int(os.environ.get("GTP_WORKERS", os.cpu_count() or 1))
        start = time.perf_counter()
        with ThreadPoolExecutor(clients) as pool:
            results = list(pool.map(one, range(clients)))
        wall = time.perf_counter() - start
        alive = httpx.get(server.url + "/health", timeout=5).status_code == 200
    finally:
        rss.stop()
        server.stop()
    counts = Counter(str(s) for s, _ in results)
    print(
        f"{clients} concurrent POST /transfer in {wall:.1f} s: statuses {dict(counts)}; server alive: {alive}"
    )
    for status in sorted(counts):
        times = sorted(t for s, t in results if str(s) == status)
        print(f"  {status}: latency min {times[0]:.1f} s, max {times[-1]:.1f} s")
    growth = rss.peak - resting
    print(
        f"server RSS: resting {resting / MB:.0f} MB, peak {rss.peak / MB:.0f} MB, "
        f"growth {growth / MB:.0f} MB = {growth / MB / max(1, workers):.0f} MB per heavy request "
        f"in flight ({workers} workers); with its helper processes: resting {resting_tree / MB:.0f} MB, "
        f"peak {rss.peak_tree / MB:.0f} MB"
    )


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--only", default="lock,hostile,load")
    parser.add_argument("--clients", type=int, default=12)
    parser.add_argument("--faces", type=int, default=170_000, help="about this many faces (a capsule)")
    parser.add_argument("--timeout", type=float, default=60.0, help="GTP_REQUEST_TIMEOUT_S of the server")
    parser.add_argument(
        "--hostile-timeout", type=float, default=20.0, help="its budget for the hostile cases"
    )
    parser.add_argument("--cases", default="", help="only the hostile cases whose name contains this")
    parser.add_argument("--rounds", type=int, default=1, help="run the hostile cases this many times over")
    args = parser.parse_args()
    sections = set(args.only.split(","))
    header("reliability")
    with tempfile.TemporaryDirectory() as folder:
        if "lock" in sections:
            rows = bench_lock(f"sqlite:///{folder}/lock.db")
            if os.environ.get("GTP_DATABASE_URL", "").startswith("postgresql"):
                rows += bench_lock(os.environ["GTP_DATABASE_URL"])
            table(rows, ["database", "grasp insert", "grasps", "write lock ms", "ms per grasp"])
        if "hostile" in sections:
            bench_hostile(folder, args.hostile_timeout, args.cases, args.rounds)
        if "load" in sections:
            bench_load(folder, args.clients, args.faces, args.timeout)
    print(load_line("load at end"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
