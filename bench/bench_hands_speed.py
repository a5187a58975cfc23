"""Speed of two trees side by side in one run: POST /grasps and POST /transfer, before and after a change.

Each tree runs in its own worker process (that tree's .venv/bin/python, its folder as cwd and first on
sys.path), serving the app in-process over Starlette's test client on a fresh SQLite file. The parent
sends the workers the same requests in turns (before, after; after, before; ...) so that whatever else
loads the machine weighs on both alike; only one worker computes at a time.

Measured, per tree:
  - POST /grasps n=--n on --mesh (default the 16k-face wt_nut_screwdriver) for each --grippers preset,
    --repeat times after one warm-up: wall-clock p50, the planner's stats.timing_ms stages (poses: the
    pose search, i.e. collision check of the rolls and closing the pads; robust; total), and from
    instrumentation inside the worker: the candidate pairs given a pose search (the planner's
    `checked`, not in the HTTP answer), the hand placements handed to CollisionChecker.collides and the
    time spent in it, and the time to build the CollisionChecker for the mesh.
  - POST /transfer of every mesh in --shared against a database of all of them (each stored as POST /parts
    stores it, default gripper), its own object excluded, or with --against catalog against the demo
    catalog as bench_service.py does: --transfer-repeat requests per mesh and mode,
    `cold` (the query-mesh cache off, as for a mesh never seen) and `repeat` (cache on, after one request
    that fills it), after one cold warm-up request in all; collides() time and placements as above.

    .venv/bin/python bench/bench_hands_speed.py --before ../wt-before [--shared ../shared/meshes]
        [--repeat 5] [--transfer-repeat 3] [--modes cold repeat] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve()
REPO = HERE.parents[1]
DEFAULT_MESH = REPO / "examples" / "meshes" / "wt_nut_screwdriver.ply"


# ---- the worker: runs inside one tree ------------------------------------------------------------
class _Worker:
    """The app of one tree, in-process, with the planner and the collision checker instrumented."""

    def __init__(self, database: Path) -> None:
        import warnings

        warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient`")
        from fastapi.testclient import TestClient

        import gtp  # noqa: F401  (before numpy: it settles how numpy and OpenBLAS round)
        import gtp.poses
        from service.settings import Settings

        try:  # service/ in layers (api/, app/, infra/)
            import service.app.usecases as usecases
            from service.api.application import create_app
        except ImportError:  # a tree from before the layers
            import service.usecases as usecases  # type: ignore[no-redef]

            from service.api import create_app  # type: ignore[no-redef]
        from service.store.migrate import upgrade

        url = f"sqlite:///{database}"
        upgrade(url)
        # a loaded machine can take longer than the service's default budget of 60 s over one POST /parts
        settings = Settings(database_url=url, request_timeout_s=3600.0)
        self.service = usecases.Service.from_settings(settings)
        self.client = TestClient(create_app(service=self.service))
        self.counts: dict[str, float] = {}
        self._instrument(gtp.poses.CollisionChecker, usecases)

    def _instrument(self, checker_class: Any, usecases: Any) -> None:
        import numpy as np

        counts = self.counts
        depth = [0]
        collides, init, plan = checker_class.collides, checker_class.__init__, usecases.plan_robot_grasps

        def timed_collides(checker: Any, gripper: Any, poses: Any, *args: Any, **kwargs: Any) -> Any:
            if depth[0]:
                return collides(checker, gripper, poses, *args, **kwargs)
            depth[0] += 1
            start = time.perf_counter()
            try:
                return collides(checker, gripper, poses, *args, **kwargs)
            finally:
                depth[0] -= 1
                counts["collides_s"] = counts.get("collides_s", 0.0) + time.perf_counter() - start
                counts["placements"] = counts.get("placements", 0) + len(np.reshape(poses, (-1, 4, 4)))

        def timed_init(checker: Any, *args: Any, **kwargs: Any) -> None:
            start = time.perf_counter()
            init(checker, *args, **kwargs)
            counts["build_s"] = counts.get("build_s", 0.0) + time.perf_counter() - start

        def counted_plan(*args: Any, **kwargs: Any) -> Any:
            result = plan(*args, **kwargs)
            counts["checked"] = counts.get("checked", 0) + int(result.stats["checked"])
            return result

        checker_class.collides, checker_class.__init__ = timed_collides, timed_init
        usecases.plan_robot_grasps = counted_plan

    def _post(self, path: str, mesh: str, data: dict) -> tuple[float, dict]:
        body = Path(mesh).read_bytes()
        self.counts.clear()
        start = time.perf_counter()
        response = self.client.post(path, files={"mesh": (Path(mesh).name, body)}, data=data)
        took = time.perf_counter() - start
        if response.status_code not in (200, 201):
            raise RuntimeError(f"POST {path} {Path(mesh).name}: {response.status_code} {response.text[:400]}")
        return took, response.json()

    def store(self, mesh: str) -> dict:
        took, body = self._post("/parts", mesh, {"name": Path(mesh).stem})
        n = sum(p["n_grasps"] for p in body["parts"])
        return {"id": body["object"]["id"], "seconds": took, "parts": len(body["parts"]), "grasps": n}

    def demo(self) -> dict:
        try:
            from service.app.usecases import load_demo
        except ImportError:  # a tree from before the layers
            from service.usecases import load_demo  # type: ignore[no-redef]

        start = time.perf_counter()
        stored = load_demo(self.service)
        return {"seconds": time.perf_counter() - start, "objects": len(stored)}

    def grasps(self, mesh: str, gripper: str, n: int) -> dict:
        took, body = self._post("/grasps", mesh, {"n": str(n), "gripper": gripper})
        stats = body["stats"]
        return {
            "seconds": took,
            "returned": len(body["grasps"]),
            "timing_ms": stats["timing_ms"],
            "attempted": stats["attempted"],
            "antipodal": stats["antipodal"],
            "collision_rejected": stats["collision_rejected"],
            "jaw_rejected": stats["jaw_rejected"],
            **dict(self.counts),
        }

    def transfer(self, mesh: str, exclude: int, cold: bool) -> dict:
        try:
            from service.infra.mesh_cache import MeshCache
        except ImportError:  # a tree from before the layers
            from service.mesh_cache import MeshCache  # type: ignore[no-redef]

        kept = self.service.meshes
        if cold:
            self.service.meshes = MeshCache(0, self.service.settings.helper_faces)
        try:
            data = {"exclude_object_id": str(exclude)} if exclude >= 0 else {}
            took, body = self._post("/transfer", mesh, data)
        finally:
            self.service.meshes = kept
        stats = body["stats"]
        return {
            "seconds": took,
            "timing_ms": stats["timing_ms"],
            "attempted": stats["attempted"],
            "valid": stats["valid"],
            "returned": len(body["grasps"]),
            **dict(self.counts),
        }

    def close(self) -> None:
        self.service.close()


def _serve(tree: Path, database: Path) -> int:
    """Answer one JSON request per stdin line with one JSON line on the original stdout."""
    sys.path.insert(0, str(tree))
    answer = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)  # whatever the app prints goes to stderr, not into the answers
    sys.stdout = sys.stderr
    worker = _Worker(database)
    for line in sys.stdin:
        request = json.loads(line)
        op = request.pop("op")
        if op == "quit":
            break
        try:
            reply: dict = {"ok": getattr(worker, op)(**request)}
        except Exception as error:  # the parent reports it and stops
            reply = {"error": f"{type(error).__name__}: {error}"}
        answer.write(json.dumps(reply) + "\n")
        answer.flush()
    worker.close()
    return 0


# ---- the parent ------------------------------------------------------------------------------------
class _Tree:
    def __init__(self, label: str, tree: Path, database: Path) -> None:
        self.label = label
        python = tree / ".venv" / "bin" / "python"
        commit = subprocess.run(
            ["git", "-C", str(tree), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
        ).stdout.strip()
        self.commit = commit
        self.process = subprocess.Popen(
            [str(python), str(HERE), "--worker", str(tree), "--database", str(database)],
            cwd=tree,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )

    def ask(self, op: str, **fields: Any) -> dict:
        assert self.process.stdin and self.process.stdout
        self.process.stdin.write(json.dumps({"op": op, **fields}) + "\n")
        self.process.stdin.flush()
        line = self.process.stdout.readline()
        if not line:
            raise SystemExit(f"{self.label}: worker ended (see its stderr above)")
        reply = json.loads(line)
        if "error" in reply:
            raise SystemExit(f"{self.label}: {reply['error']}")
        return reply["ok"]

    def close(self) -> None:
        assert self.process.stdin
        self.process.stdin.write(json.dumps({"op": "quit"}) + "\n")
        self.process.stdin.flush()
        self.process.wait(timeout=120)


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"loadavg {one:.2f} {five:.2f} {fifteen:.2f} on {os.cpu_count()} cores"


def _turns(trees: list[_Tree], i: int) -> list[_Tree]:
    """Both trees, the first one first on even turns and last on odd ones."""
    return trees if i % 2 == 0 else trees[::-1]


def _median(values: list[float]) -> float:
    return statistics.median(values) if values else float("nan")


def _bench_grasps(trees: list[_Tree], args: argparse.Namespace, out: dict) -> None:
    mesh = str(args.mesh.resolve())
    print(f"\n== POST /grasps n={args.n} on {args.mesh.name}, {args.repeat} runs after a warm-up ({_load()})")
    for gripper in args.grippers:
        runs: dict[str, list[dict]] = {t.label: [] for t in trees}
        for tree in trees:
            tree.ask("grasps", mesh=mesh, gripper=gripper, n=args.n)  # warm-up: voxelised hands, imports
        for i in range(args.repeat):
            for tree in _turns(trees, i):
                runs[tree.label].append(tree.ask("grasps", mesh=mesh, gripper=gripper, n=args.n))
        out.setdefault("grasps", {})[gripper] = runs
        for tree in trees:
            r = runs[tree.label]
            wall = sorted(x["seconds"] for x in r)
            stage = {s: _median([x["timing_ms"][s] for x in r]) for s in r[0]["timing_ms"]}
            checked = r[0].get("checked", 0)
            placements = r[0].get("placements", 0)
            collide_ms = _median([1e3 * x.get("collides_s", 0.0) for x in r])
            build_ms = _median([1e3 * x.get("build_s", 0.0) for x in r])
            print(
                f"{gripper:13} {tree.label:6} p50 {_median(wall):6.2f} s "
                f"(min {wall[0]:.2f}, max {wall[-1]:.2f}) returned {r[0]['returned']} | stages ms: "
                + ", ".join(f"{s} {v:.0f}" for s, v in stage.items())
            )
            print(
                f"{'':13} {'':6} pairs checked {checked}, collision rejected {r[0]['collision_rejected']}, "
                f"jaw rejected {r[0]['jaw_rejected']}; poses stage {stage['poses'] / max(checked, 1):.3f} ms "
                f"per pair; collides() {collide_ms:.0f} ms over {placements} placements = "
                f"{1e3 * collide_ms / max(placements, 1):.1f} us per placement; "
                f"checker build {build_ms:.0f} ms"
            )
        print(f"  ({_load()})")


def _bench_transfer(trees: list[_Tree], args: argparse.Namespace, out: dict) -> None:
    meshes = sorted(args.shared.glob("*.ply"))
    if not meshes:
        print(f"\nskipped: POST /transfer ({args.shared} holds no .ply)")
        return
    ids: dict[str, dict[str, int]] = {t.label: {} for t in trees}
    store_s: dict[str, float] = {t.label: 0.0 for t in trees}
    if args.against == "catalog":
        print(f"\n== the demo catalog stored as `gtp demo` stores it ({_load()})")
        for tree in trees:
            store_s[tree.label] = tree.ask("demo")["seconds"]
            ids[tree.label] = {path.stem: -1 for path in meshes}  # nothing of the query's own to exclude
    else:
        print(f"\n== POST /parts of the {len(meshes)} meshes in {args.shared} ({_load()})")
        for i, path in enumerate(meshes):
            for tree in _turns(trees, i):
                stored = tree.ask("store", mesh=str(path.resolve()))
                ids[tree.label][path.stem] = stored["id"]
                store_s[tree.label] += stored["seconds"]
    for tree in trees:
        print(f"  {tree.label}: stored in {store_s[tree.label]:.1f} s")
    modes = args.modes
    against = "the catalog" if args.against == "catalog" else "the others"
    print(
        f"\n== POST /transfer, each mesh against {against}, "
        f"{args.transfer_repeat} runs per mode "
        f"({', '.join(modes)}; one cold warm-up in all, and for `repeat` one per mesh to fill the cache)"
    )
    first = str(meshes[0].resolve())
    for tree in trees:  # warm-up: the index load, the voxelised hand
        tree.ask("transfer", mesh=first, exclude=ids[tree.label][meshes[0].stem], cold=True)
    rows: dict[str, dict[str, dict[str, list[dict]]]] = {}
    for i, path in enumerate(meshes):
        mesh = str(path.resolve())
        rows[path.stem] = {t.label: {m: [] for m in modes} for t in trees}
        for mode in modes:
            if mode == "repeat":
                for tree in trees:  # the mesh enters the cache
                    tree.ask("transfer", mesh=mesh, exclude=ids[tree.label][path.stem], cold=False)
            for j in range(args.transfer_repeat):
                for tree in _turns(trees, i + j):
                    got = tree.ask(
                        "transfer", mesh=mesh, exclude=ids[tree.label][path.stem], cold=mode == "cold"
                    )
                    rows[path.stem][tree.label][mode].append(got)
        cells = []
        for tree in trees:
            r = rows[path.stem][tree.label]
            times = " ".join(f"{m} {_median([x['seconds'] for x in r[m]]):5.2f}" for m in modes)
            last = r[modes[0]][0]
            cells.append(f"{tree.label} {times} s, valid {last['valid']:4d} of {last['attempted']:4d}")
        print(f"{path.stem:22} " + " | ".join(cells) + f"  ({_load()})", flush=True)
    out["transfer"] = rows
    print()
    for tree in trees:
        for mode in modes:
            p50s = sorted(_median([x["seconds"] for x in rows[m][tree.label][mode]]) for m in rows)
            stages = rows[next(iter(rows))][tree.label][mode][0]["timing_ms"]
            per_stage = {
                s: _median(
                    [_median([x["timing_ms"].get(s, 0.0) for x in rows[m][tree.label][mode]]) for m in rows]
                )
                for s in stages
            }
            every = [x for m in rows for x in rows[m][tree.label][mode]]
            placements = sum(x.get("placements", 0) for x in every)
            collide_s = sum(x.get("collides_s", 0.0) for x in every)
            print(
                f"{tree.label:6} {mode:6}: median over meshes of the per-mesh p50 {_median(p50s):.2f} s, "
                f"max {p50s[-1]:.2f} s, {sum(p <= 1.5 for p in p50s)} of {len(p50s)} at or under 1.5 s | "
                "median stage ms: " + ", ".join(f"{s} {v:.0f}" for s, v in per_stage.items())
            )
            print(
                f"{'':6} {'':6}  collides(): {collide_s / len(every) * 1e3:.0f} ms a request, "
                f"{1e6 * collide_s / max(placements, 1):.1f} us per placement ({placements} placements)"
            )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--worker", type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument("--database", type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument("--before", type=Path, required="--worker" not in sys.argv, help="the tree to compare")
    p.add_argument("--after", type=Path, default=REPO, help="default: this script's tree")
    p.add_argument("--mesh", type=Path, default=DEFAULT_MESH, help="POST /grasps mesh")
    p.add_argument("--grippers", nargs="+", default=["franka", "robotiq-2f85"])
    p.add_argument("--n", type=int, default=100)
    p.add_argument("--repeat", type=int, default=5, help="POST /grasps runs per tree and preset")
    p.add_argument("--shared", type=Path, default=REPO.parent / "shared" / "meshes", help="transfer meshes")
    p.add_argument("--transfer-repeat", type=int, default=3)
    p.add_argument(
        "--against",
        choices=["shared", "catalog"],
        default="shared",
        help="the database: every --shared mesh (each query's own excluded) or the demo catalog",
    )
    p.add_argument("--modes", nargs="+", choices=["cold", "repeat"], default=["cold", "repeat"])
    p.add_argument("--skip", choices=["grasps", "transfer"], nargs="*", default=[])
    p.add_argument("--json", type=Path, default=None, help="write every measurement here")
    p.add_argument("--tmp", type=Path, default=Path("/tmp/bench_hands_speed"))
    args = p.parse_args()
    if args.worker is not None:
        return _serve(args.worker.resolve(), args.database)

    args.tmp.mkdir(parents=True, exist_ok=True)
    for db in args.tmp.glob("*.db"):
        db.unlink()
    trees = [
        _Tree("before", args.before.resolve(), args.tmp / "before.db"),
        _Tree("after", args.after.resolve(), args.tmp / "after.db"),
    ]
    out: dict[str, Any] = {"commits": {t.label: t.commit for t in trees}, "load_start": os.getloadavg()}
    print("trees: " + ", ".join(f"{t.label} {t.commit}" for t in trees) + f"; {_load()}")
    start = time.perf_counter()
    try:
        if "grasps" not in args.skip:
            _bench_grasps(trees, args, out)
        if "transfer" not in args.skip:
            _bench_transfer(trees, args, out)
    finally:
        for tree in trees:
            tree.close()
    out["load_end"] = os.getloadavg()
    print(f"\n{time.perf_counter() - start:.0f} s in all; {_load()}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
