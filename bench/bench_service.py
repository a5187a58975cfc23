"""Service latency: POST /parts and POST /transfer of real meshes against the demo catalog.

Runs the app in-process over httpx on a fresh SQLite file (or --database-url), loads the demo catalog
through the same use-case as `gtp demo`, then per mesh prints:
  - POST /parts time for the mesh (store: segment + plan + write)
  - POST /transfer latency p50 / p90 / max over --repeat runs with the mesh's own object excluded, and
    the per-stage medians the service reports, twice:
      cold    the query-mesh cache off: every request segments the mesh and builds its ray and
              collision structures, as for a mesh the service has never seen
      repeat  the cache on (the default): the same geometry sent again skips that preparation

    .venv/bin/python bench/bench_service.py [--mesh M.ply ...] [--repeat 10]
    .venv/bin/python bench/bench_service.py --all-shared --repeat 3    # every mesh in --meshes
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

from _common import load_line, parser, skip

warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient`")

DEFAULT_MESH = "wt_nut_screwdriver.ply"  # in --meshes


def _measure(client, files: dict, query: dict, repeat: int) -> tuple[list[float], list[dict], dict]:
    latencies, stages = [], []
    body: dict = {}
    for _ in range(repeat):
        start = time.perf_counter()
        response = client.post("/transfer", files=files, data=query)
        latencies.append(time.perf_counter() - start)
        if response.status_code != 200:
            raise RuntimeError(f"POST /transfer failed: {response.status_code} {response.text}")
        body = response.json()
        stages.append(body["stats"]["timing_ms"])
    return sorted(latencies), stages, body


def _report(label: str, latencies: list[float], stages: list[dict]) -> float:
    p50 = statistics.median(latencies)
    p90 = latencies[min(len(latencies) - 1, int(0.9 * len(latencies)))]
    medians = ", ".join(f"{s} {statistics.median(x[s] for x in stages):.0f}" for s in stages[0])
    print(f"  {label:>6}: p50 {p50:.2f} s, p90 {p90:.2f} s, max {latencies[-1]:.2f} s | ms: {medians}")
    return p50


def _one_mesh(service, client, path: Path, repeat: int, method: str) -> tuple[float, float]:
    from service.infra.mesh_cache import MeshCache

    data = path.read_bytes()
    files = {"mesh": (path.name, data)}
    start = time.perf_counter()
    stored = client.post("/parts", files=files, data={"name": path.stem})
    parts_s = time.perf_counter() - start
    if stored.status_code not in (200, 201):
        raise RuntimeError(f"POST /parts failed: {stored.status_code} {stored.text}")
    body = stored.json()
    print(
        f"{path.name}: {body['object']['n_faces']} faces; POST /parts {len(body['parts'])} parts, "
        f"{sum(p['n_grasps'] for p in body['parts'])} grasps in {parts_s:.2f} s"
    )
    query = {"exclude_object_id": body["object"]["id"], "method": method}
    kept = service.meshes
    service.meshes = MeshCache(0, service.settings.helper_faces)
    client.post("/transfer", files=files, data=query)  # warm-up (imports, index load)
    cold, cold_stages, _ = _measure(client, files, query, repeat)
    service.meshes = kept
    client.post("/transfer", files=files, data=query)  # the mesh enters the cache
    warm, warm_stages, out = _measure(client, files, query, repeat)
    cold_p50 = _report("cold", cold, cold_stages)
    warm_p50 = _report("repeat", warm, warm_stages)
    stats = out["stats"]
    print(f"  attempted {stats['attempted']}, valid {stats['valid']}, returned {len(out['grasps'])}")
    return cold_p50, warm_p50


def main() -> int:
    p = parser(__doc__)
    p.add_argument("--mesh", type=Path, nargs="+", default=None, help=f"meshes (default: {DEFAULT_MESH})")
    p.add_argument("--all-shared", action="store_true", help="every .ply in --meshes")
    p.add_argument("--repeat", type=int, default=10)
    p.add_argument("--database-url", default=None)
    p.add_argument("--method", default="gtp", choices=["gtp", "paper"], help="transfer method")
    args = p.parse_args()
    if args.all_shared:
        meshes = sorted(args.meshes.glob("*.ply"))
    else:
        meshes = args.mesh or [args.meshes / DEFAULT_MESH]
    meshes = [m for m in meshes if m.exists()]
    if not meshes:
        skip("no mesh to transfer", args.meshes)
        return 0

    from fastapi.testclient import TestClient

    from service.api.application import create_app
    from service.app.usecases import Service, load_demo
    from service.settings import Settings
    from service.store.migrate import upgrade

    print(load_line("load at start"))
    with tempfile.TemporaryDirectory() as folder:
        url = args.database_url or f"sqlite:///{folder}/bench.db"
        upgrade(url)
        service = Service.from_settings(Settings(database_url=url))
        start = time.perf_counter()
        load_demo(service)
        print(f"demo catalog loaded in {time.perf_counter() - start:.1f} s")
        client = TestClient(create_app(service=service))
        results = [_one_mesh(service, client, path, args.repeat, args.method) for path in meshes]
        service.close()
    if len(results) > 1:
        cold = sorted(c for c, _ in results)
        print(
            f"over {len(results)} meshes, p50 per mesh: cold median {statistics.median(cold):.2f} s, "
            f"max {cold[-1]:.2f} s; repeat median {statistics.median(w for _, w in results):.2f} s"
        )
    print(load_line("load at end"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
