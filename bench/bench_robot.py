"""Robot-ready grasps: planning time, collision rejections, robust quality and pose evaluation cost.

1. plan_robot_grasps(mesh, 100, gripper) on wt_nut_screwdriver.ply (16,180 faces) for both presets, warm
   mesh (RayCaster and CollisionChecker built once, outside the timing; their build time printed apart).
2. Share of antipodal candidates (sample_grasp_candidates, 800 draws) with no collision-free roll, per
   demo catalog object and preset.
3. Robust quality (RobustModel defaults) of every antipodal candidate with a collision-free franka pose on
   the catalog: mean, spread, Pearson and Spearman correlation with `quality`, cost per grasp.
4. evaluate_poses of 2,000 poses on the screwdriver (planned poses, jittered; target <= 10 s).

    .venv/bin/python bench/bench_robot.py [--meshes DIR] [--seeds 3]
"""

from __future__ import annotations

import statistics
import time

import _common  # noqa: F401  (first: it imports gtp before numpy)
import numpy as np
from _common import header, load_line, load_mesh, parser, skip, table, verdict
from scipy.stats import pearsonr, spearmanr

from gtp.catalog import demo_catalog
from gtp.grasps import sample_grasp_candidates
from gtp.gripper import PRESETS
from gtp.poses import CollisionChecker, choose_poses
from gtp.rays import RayCaster
from gtp.robot_grasps import evaluate_poses, plan_robot_grasps
from gtp.robust import RobustModel, robust_quality

TARGET_MESH = "wt_nut_screwdriver"
N_GRASPS = 100
N_POSES = 2000
MU = 0.5


def bench_plan(mesh, seeds: int) -> None:
    t0 = time.perf_counter()
    caster, checker = RayCaster(mesh), CollisionChecker(mesh)
    print(f"build RayCaster + CollisionChecker: {(time.perf_counter() - t0) * 1e3:.0f} ms")
    rows = []
    for name, gripper in PRESETS.items():
        plan_robot_grasps(
            mesh, N_GRASPS, gripper, MU, rng=np.random.default_rng(99), caster=caster, checker=checker
        )
        times, results = [], []
        for seed in range(seeds):
            start = time.perf_counter()
            result = plan_robot_grasps(
                mesh, N_GRASPS, gripper, MU, rng=np.random.default_rng(seed), caster=caster, checker=checker
            )
            times.append(time.perf_counter() - start)
            results.append(result)
        s = results[0].stats
        rows.append(
            [
                name,
                f"{statistics.median(times) * 1e3:.0f}",
                f"{min(times) * 1e3:.0f}-{max(times) * 1e3:.0f}",
                str(min(len(r.grasps) for r in results)),
                f"{s['candidates']}/{s['antipodal']}/{s['checked']}/{s['collision_rejected']}/{s['jaw_rejected']}",
                f"{np.mean([r.grasps.robust_quality.mean() for r in results]):.3f}",
                f"{np.mean([r.grasps.grasps.quality.mean() for r in results]):.3f}",
            ]
        )
    table(
        rows, ["gripper", "median ms", "range ms", "kept", "cand/antip/checked/coll/jaw", "robust", "quality"]
    )


def bench_catalog() -> None:
    rows, robust_all, quality_all, cost = [], [], [], []
    model = RobustModel()
    for obj in demo_catalog():
        caster, checker = RayCaster(obj.mesh), CollisionChecker(obj.mesh)
        row = [obj.name]
        for name, gripper in PRESETS.items():
            rng = np.random.default_rng(0)
            valid, cands = sample_grasp_candidates(
                caster, 800, gripper_width=gripper.max_opening, mu=MU, rng=rng
            )
            cands = cands.take(valid)
            choice = choose_poses(checker, gripper, cands.contacts)
            row.append(f"{1 - choice.collision_free.mean():.2f} of {len(cands)}")
            if name == "franka":
                free = choice.collision_free
                start = time.perf_counter()
                r = robust_quality(caster, gripper, choice.pose[free], MU, np.random.default_rng(1), model)
                cost.append((time.perf_counter() - start) / max(int(free.sum()), 1))
                robust_all.append(r)
                quality_all.append(cands.quality[free])
                row.append(f"{r.mean():.3f} +- {r.std():.3f}")
        rows.append(row)
    table(rows, ["object", "franka removed", "franka robust", "robotiq-2f85 removed"])
    robust, quality = np.concatenate(robust_all), np.concatenate(quality_all)
    print(
        f"robust quality over the catalog (franka, {len(robust)} collision-free antipodal grasps, "
        f"{model.n_samples} samples): mean {robust.mean():.3f}, sd {robust.std():.3f}, "
        f"quartiles {' / '.join(f'{v:.3f}' for v in np.percentile(robust, [25, 50, 75]))}"
    )
    print(
        f"correlation with quality: Pearson {pearsonr(robust, quality)[0]:.3f}, "
        f"Spearman {spearmanr(robust, quality)[0]:.3f}; "
        f"cost {np.median(cost) * 1e6:.0f} us per grasp (median)"
    )


def bench_evaluate(mesh) -> None:
    caster, checker = RayCaster(mesh), CollisionChecker(mesh)
    planned = plan_robot_grasps(
        mesh, N_GRASPS, "franka", MU, rng=np.random.default_rng(0), caster=caster, checker=checker
    )
    rng = np.random.default_rng(7)
    poses = np.repeat(planned.grasps.pose, N_POSES // len(planned.grasps) + 1, axis=0)[:N_POSES].copy()
    poses[:, :3, 3] += rng.normal(0, 0.004, (N_POSES, 3))  # jitter: some poses miss or collide
    evaluate_poses(
        mesh, poses[:50], "franka", MU, rng=np.random.default_rng(0), caster=caster, checker=checker
    )
    start = time.perf_counter()
    result = evaluate_poses(
        mesh, poses, "franka", MU, rng=np.random.default_rng(0), caster=caster, checker=checker
    )
    warm = time.perf_counter() - start
    start = time.perf_counter()
    evaluate_poses(mesh, poses, "franka", MU, rng=np.random.default_rng(0))
    cold = time.perf_counter() - start
    print(
        f"evaluate_poses of {N_POSES} poses: {warm:.2f} s warm, "
        f"{cold:.2f} s with the caster and checker built inside "
        f"[{verdict(cold, 10.0, at_most=True)} <= 10 s]; closed {result.closed.mean():.2f}, "
        f"collision-free {result.collision_free.mean():.2f}, valid {result.valid.mean():.2f}"
    )


def main() -> int:
    p = parser(__doc__)
    p.add_argument("--seeds", type=int, default=3)
    args = p.parse_args()
    header("robot-ready grasps")
    path = args.meshes / f"{TARGET_MESH}.ply"
    mesh = load_mesh(path) if path.exists() else None
    print(f"== plan {N_GRASPS} robust, collision-free grasps on {TARGET_MESH}")
    if mesh is None:
        skip(TARGET_MESH, args.meshes)
    else:
        print(f"{len(mesh.faces)} faces")
        bench_plan(mesh, args.seeds)
    print("== collision rejections (share of antipodal candidates with no free roll) and robust quality")
    bench_catalog()
    print(f"== evaluate_poses, {N_POSES} poses")
    if mesh is None:
        skip(TARGET_MESH, args.meshes)
    else:
        bench_evaluate(mesh)
    print(load_line("load at end"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
