"""Robot-ready grasps through the service: ingest, POST /grasps, /transfer and /grasps/evaluate timings.

Runs the app in-process over Starlette's httpx client on a fresh SQLite file (or --database-url), and
prints:
  - ingest time per demo object (POST /parts path: segment + robust collision-free planning + write)
  - POST /grasps time for --n robust, collision-free grasps on the 16k-face screwdriver
  - POST /transfer latency p50 / max on it against the demo catalog
  - POST /grasps/evaluate time for --poses poses on it

    .venv/bin/python bench/bench_robot_service.py [--mesh examples/meshes/wt_nut_screwdriver.ply]
        [--gripper robotiq-2f85] [--repeat 5] [--n 100] [--poses 2000]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

import _common

warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient`")

DEFAULT_MESH = _common.DEFAULT_MESHES / "wt_nut_screwdriver.ply"


def _ingest(service, gripper: str) -> None:  # type: ignore[no-untyped-def]
    from gtp.catalog import demo_catalog
    from service.app.usecases import export_ply, read_mesh, store_object

    total = 0.0
    for item in demo_catalog():
        data = export_ply(item.mesh)
        start = time.perf_counter()
        stored = store_object(
            service,
            data,
            read_mesh(service, data, "ply"),
            name=item.name,
            category=item.category,
            grasps_per_part=service.settings.grasps_per_part,
            mu=0.5,
            gripper=gripper,
        )
        took = time.perf_counter() - start
        total += took
        n = sum(p.n_grasps for p in stored.row.parts)
        print(f"  ingest {item.name:<22} {len(item.mesh.faces):>6} faces, {n:>4} grasps: {took:6.2f} s")
    print(f"  ingest of the demo catalog: {total:.1f} s")


def _timed_post(client, path: str, files: dict, data: dict) -> tuple[float, dict]:  # type: ignore[no-untyped-def]
    start = time.perf_counter()
    response = client.post(path, files=files, data=data)
    took = time.perf_counter() - start
    if response.status_code != 200:
        raise SystemExit(f"POST {path} failed: {response.status_code} {response.text}")
    return took, response.json()


def main() -> int:
    parser = _common.parser(__doc__)
    parser.add_argument("--mesh", type=Path, default=DEFAULT_MESH)
    parser.add_argument("--gripper", default="robotiq-2f85")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--n", type=int, default=100)
    parser.add_argument("--poses", type=int, default=2000)
    parser.add_argument("--database-url", default=None)
    args: argparse.Namespace = parser.parse_args()
    from fastapi.testclient import TestClient

    from service.api.application import create_app
    from service.app.usecases import Service
    from service.settings import Settings
    from service.store.migrate import upgrade

    print(_common.load_line())
    with tempfile.TemporaryDirectory() as folder:
        url = args.database_url or f"sqlite:///{folder}/bench.db"
        upgrade(url)
        service = Service.from_settings(Settings(database_url=url))
        print(f"ingest (gripper {args.gripper}, {service.settings.grasps_per_part} grasps per part):")
        _ingest(service, args.gripper)
        if not args.mesh.exists():
            _common.skip(f"POST /grasps, /transfer, /grasps/evaluate on {args.mesh.name}", args.mesh.parent)
            return 0
        client = TestClient(create_app(service=service))
        files = {"mesh": (args.mesh.name, args.mesh.read_bytes())}
        gripper = {"gripper": args.gripper}

        took, body = _timed_post(client, "/grasps", files, {**gripper, "n": args.n})
        stats = body["stats"]
        robust = [g["robust_quality"] for g in body["grasps"]]
        print(
            f"POST /grasps n={args.n} on {args.mesh.name}: {took:.2f} s for {len(body['grasps'])} robust, "
            f"collision-free grasps (antipodal {stats['antipodal']}, collision rejected "
            f"{stats['collision_rejected']}, jaw rejected {stats['jaw_rejected']}; "
            f"robust quality mean {statistics.fmean(robust):.2f})"
        )
        poses = [g["pose"] for g in body["grasps"]]

        _timed_post(client, "/transfer", files, gripper)  # warm-up
        runs = [_timed_post(client, "/transfer", files, gripper) for _ in range(args.repeat)]
        latencies = sorted(t for t, _ in runs)
        last = runs[-1][1]["stats"]
        print(
            f"POST /transfer on {args.mesh.name} against the demo catalog, {args.repeat} runs: "
            f"p50 {statistics.median(latencies):.2f} s, max {latencies[-1]:.2f} s; attempted "
            f"{last['attempted']}, valid {last['valid']}, collision rejected {last['collision_rejected']}, "
            f"planned {last['planned']}"
        )
        for stage in runs[-1][1]["stats"]["timing_ms"]:
            median = statistics.median(r["stats"]["timing_ms"][stage] for _, r in runs)
            print(f"  {stage:>9}: median {median:8.1f} ms")

        many = [poses[i % len(poses)] for i in range(args.poses)]
        took, body = _timed_post(client, "/grasps/evaluate", files, {**gripper, "poses": json.dumps(many)})
        valid = sum(g["valid"] for g in body["grasps"])
        print(f"POST /grasps/evaluate of {args.poses} poses: {took:.2f} s ({valid} valid)")
        service.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
