"""Grasps from single depth views of the development meshes standing on a table (issue 32's measurement).

Each mesh is put in its most likely resting pose on a table (z = 0) and seen by a 640 x 480 camera
(gtp.depth_render.standard_view: 0.45 m or 2.2 object sizes away, raised 30-60 degrees, views 70 degrees
apart) with 1 mm depth noise. Each view goes in twice, as a point file (binary PLY of the depth image's
points) and as a depth image (16-bit millimetre PNG with intrinsics and extrinsics), through the same
steps as POST /grasps: read, gtp.partial.observe, gtp.partial.plan_partial_grasps. Per view:

  grasps   how many grasps came back (target >= 20)
  valid    share valid against the FULL true mesh with the table, by the checks of POST /grasps/evaluate
           (gtp.robot_grasps.evaluate_poses: the pads closed on the true surface, collision-free sweep,
           force closure) (target >= 80 %)
  collide  share whose real-hand sweep meets the true object or the table (target <= 2 %)
  seconds  bytes in to grasps out (target p50 <= 1.5 s)

Usage: .venv/bin/python bench/bench_partial.py [--gripper robotiq-2f85] [--views 3] [--n 24] [--only NAME ...]
"""

from __future__ import annotations

import json
import sys
import time

import _common  # noqa: F401  (first: it imports gtp before numpy)
import numpy as np
from _common import REPO, header, load_mesh, parser, table

from gtp.depth_render import TABLE_PLANE, on_table, standard_view  # noqa: E402
from gtp.partial import observe, plan_partial_grasps  # noqa: E402
from gtp.pointfile import depth_to_points, read_cloud, read_depth, write_ply_points, write_png16  # noqa: E402
from gtp.poses import CollisionChecker  # noqa: E402
from gtp.rays import RayCaster  # noqa: E402
from gtp.robot_grasps import evaluate_poses, plan_robot_grasps  # noqa: E402

# The meshes the partial-view settings were tuned on (looked at while choosing them) and the ones that
# were not (never run before the measurement in bench/results/partial_views.md).
TUNED = ("gz_coke_can", "wt_rubber_mallet", "gz_cordless_drill", "wt_screwdriver", "wt_hammer")
HELD_OUT = ("wt_nut_screwdriver", "wt_machinist_hammer", "gz_door_handle", "gz_saucepan")


def run_view(mesh, truth_caster, truth_checker, index, kind, gripper, n, seed):
    view = standard_view(mesh, index, caster=truth_caster, seed=seed)
    if kind == "cloud":
        data = write_ply_points(view.points())
        t0 = time.perf_counter()
        points, _ = read_cloud(data, "ply")
    else:
        data = write_png16(np.round(view.depth * 1000.0).astype(np.uint16))
        t0 = time.perf_counter()
        points = depth_to_points(read_depth(data, "png"), view.intrinsics, view.extrinsics)
    seen = observe(points, view.viewpoint)
    plan = plan_partial_grasps(seen, n, gripper, rng=np.random.default_rng(seed))
    seconds = time.perf_counter() - t0
    poses = plan.result.grasps.pose
    row = {"view": index, "kind": kind, "grasps": len(poses), "seconds": seconds, "parts": len(seen.parts)}
    if len(poses):
        ev = evaluate_poses(
            mesh, poses, gripper, rng=np.random.default_rng(1), caster=truth_caster, checker=truth_checker
        )
        row["valid"] = float(ev.valid.mean())
        row["collide"] = float((~ev.collision_free).mean())
        row["observed_contacts"] = float(plan.observed_contacts.mean())
    row["stats"] = plan.result.stats
    row["timing_ms"] = {**seen.timing_ms, **plan.timing_ms}
    return row


def reference(args) -> None:
    """What the full-mesh planner (gtp.robot_grasps.plan_robot_grasps, the same hand and table) finds on
    each placed mesh: the ceiling a single view is measured against."""
    header(f"full-mesh reference, {args.gripper}, n={args.n}")
    rows = []
    for name in args.only or [*TUNED, *HELD_OUT]:
        mesh = on_table(load_mesh(args.meshes / f"{name}.ply"))
        checker = CollisionChecker(mesh, TABLE_PLANE)
        t0 = time.perf_counter()
        result = plan_robot_grasps(
            mesh, args.n, args.gripper, rng=np.random.default_rng(args.seed), checker=checker
        )
        seconds = time.perf_counter() - t0
        rows.append(
            [name, f"{np.round(mesh.extents, 3).tolist()}", str(len(result.grasps)), f"{seconds:.1f}"]
        )
        print(json.dumps({"mesh": name, "grasps": len(result.grasps), "seconds": seconds}), flush=True)
    table(rows, ["mesh (resting pose)", "extents m", "grasps", "seconds"])


def main() -> None:
    p = parser(__doc__)
    p.add_argument("--gripper", default="robotiq-2f85")
    p.add_argument("--views", type=int, default=3)
    p.add_argument("--first-view", type=int, default=0)
    p.add_argument("--n", type=int, default=24)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--only", nargs="*", default=None)
    p.add_argument("--kinds", nargs="*", default=["cloud", "depth"])
    p.add_argument("--out", default=None, help="JSON lines of every view (default: print only)")
    p.add_argument(
        "--reference",
        action="store_true",
        help="instead: the full-mesh planner on each placed mesh and table",
    )
    args = p.parse_args()
    if args.reference:
        reference(args)
        return
    header(
        f"partial views, {args.gripper}, n={args.n}, "
        f"views {args.first_view}..{args.first_view + args.views - 1}"
    )
    rows = []
    names = args.only or [*TUNED, *HELD_OUT]
    for name in names:
        mesh = on_table(load_mesh(args.meshes / f"{name}.ply"))
        caster = RayCaster(mesh)
        checker = CollisionChecker(mesh, TABLE_PLANE)
        for index in range(args.first_view, args.first_view + args.views):
            for kind in args.kinds:
                row = {"mesh": name, "set": "tuned" if name in TUNED else "held-out", "gripper": args.gripper}
                row.update(run_view(mesh, caster, checker, index, kind, args.gripper, args.n, args.seed))
                rows.append(row)
                print(
                    json.dumps({k: v for k, v in row.items() if k not in ("stats", "timing_ms")}), flush=True
                )
    if args.out:
        with open(REPO / args.out, "a") as f:
            for row in rows:
                f.write(json.dumps(row) + "\n")
    summary = []
    for group in ("tuned", "held-out"):
        for kind in args.kinds:
            sel = [r for r in rows if r["set"] == group and r["kind"] == kind]
            if not sel:
                continue
            grasps = np.array([r["grasps"] for r in sel])
            total = grasps.sum()
            valid = sum(r.get("valid", 0) * r["grasps"] for r in sel) / max(total, 1)
            collide = sum(r.get("collide", 0) * r["grasps"] for r in sel) / max(total, 1)
            summary.append([
                f"{group} {kind}", str(len(sel)), f"{np.median(grasps):.0f}", f"{(grasps >= 20).mean():.0%}",
                f"{valid:.1%}", f"{collide:.1%}", f"{np.median([r['seconds'] for r in sel]):.2f}",
            ])  # fmt: skip
    table(summary, ["set", "views", "grasps p50", ">=20", "valid", "collide", "p50 s"])
    sys.stdout.flush()


if __name__ == "__main__":
    main()
