"""Service latency: POST /parts and POST /transfer of a real 16k-face mesh against the demo catalog.

Runs the app in-process over httpx on a fresh SQLite file (or GTP_DATABASE_URL if set), loads the
demo catalog through the same use-case as `gtp demo`, then prints:
  - POST /parts time for the mesh (store: segment + plan + write)
  - POST /transfer latency p50 / p90 / max over --repeat runs, with the per-stage timing of the service

    .venv/bin/python bench/bench_service.py [--mesh ../shared/meshes/wt_nut_screwdriver.ply] [--repeat 10]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient`")

DEFAULT_MESH = Path(__file__).resolve().parents[2] / "shared" / "meshes" / "wt_nut_screwdriver.ply"


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--mesh", type=Path, default=DEFAULT_MESH)
    parser.add_argument("--repeat", type=int, default=10)
    parser.add_argument("--database-url", default=None)
    parser.add_argument("--method", default="gtp", choices=["gtp", "paper"], help="transfer method")
    args = parser.parse_args()
    if not args.mesh.exists():
        print(f"skipped: {args.mesh} is not here (the shared mesh folder is not part of the project)")
        return 0

    from fastapi.testclient import TestClient

    from service.api import create_app
    from service.settings import Settings
    from service.store.migrate import upgrade
    from service.usecases import Service, load_demo

    with tempfile.TemporaryDirectory() as folder:
        url = args.database_url or f"sqlite:///{folder}/bench.db"
        upgrade(url)
        settings = Settings(database_url=url)
        service = Service.from_settings(settings)
        start = time.perf_counter()
        load_demo(service)
        print(f"demo catalog loaded in {time.perf_counter() - start:.1f} s")
        client = TestClient(create_app(service=service))
        data = args.mesh.read_bytes()
        files = {"mesh": (args.mesh.name, data)}

        start = time.perf_counter()
        stored = client.post("/parts", files=files, data={"name": args.mesh.stem})
        parts_s = time.perf_counter() - start
        if stored.status_code != 201:
            print(f"POST /parts failed: {stored.status_code} {stored.text}", file=sys.stderr)
            return 1
        body = stored.json()
        print(
            f"POST /parts {args.mesh.name}: {body['object']['n_faces']} faces, {len(body['parts'])} parts, "
            f"{sum(p['n_grasps'] for p in body['parts'])} grasps in {parts_s:.2f} s"
        )
        object_id = body["object"]["id"]

        latencies, stages = [], []
        query = {"exclude_object_id": object_id, "method": args.method}
        client.post("/transfer", files=files, data=query)  # warm-up
        for _ in range(args.repeat):
            start = time.perf_counter()
            response = client.post("/transfer", files=files, data=query)
            latencies.append(time.perf_counter() - start)
            if response.status_code != 200:
                print(f"POST /transfer failed: {response.status_code} {response.text}", file=sys.stderr)
                return 1
            stages.append(response.json()["stats"]["timing_ms"])
        stats = response.json()["stats"]
        latencies.sort()
        p50 = statistics.median(latencies)
        p90 = latencies[min(len(latencies) - 1, int(0.9 * len(latencies)))]
        print(
            f"POST /transfer {args.mesh.name} (method {args.method}, own object excluded), "
            f"{args.repeat} runs: p50 {p50:.2f} s, p90 {p90:.2f} s, max {latencies[-1]:.2f} s"
        )
        for stage in stages[0]:
            print(f"  {stage:>9}: median {statistics.median(s[stage] for s in stages):8.1f} ms")
        returned = len(response.json()["grasps"])
        print(f"  attempted {stats['attempted']}, valid {stats['valid']}, returned {returned}")
        service.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
