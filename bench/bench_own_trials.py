"""gtp's own trials as the second reference (not ACRONYM's): planned Franka Hand grasps on the repository's
real meshes through the MuJoCo trial as it was (the hand's rated 70 N, a 2 cm / 10 degree shake) and as it is
(10 N, 6 cm / 30 degrees), and how robust quality ranks their outcomes.

Per mesh: --n grasps planned with gtp.robot_grasps.plan_robot_grasps (franka, mu 0.5, seed 0), each tried once
in both trials (mass: --density times volume, the hull's for a mesh that is not watertight; friction 0.5);
pass rates, the share of grasps both trials judge alike, and the AUC of robust quality against each trial's
outcome (planned grasps are the best robust quality first, so the range is narrow).

    .venv/bin/python bench/bench_own_trials.py [--n 60] [--names gz_door_handle,gz_saucepan] [--density 150]
"""

from __future__ import annotations

import time
from dataclasses import replace

import _common  # noqa: F401  (first: it imports gtp before numpy)
import numpy as np
from _common import header, load_mesh, parser, table
from bench_judgments import auc

from gtp.robot_grasps import plan_robot_grasps
from gtp.trial_mujoco import MujocoTrial, simulate_grasps

BEFORE = MujocoTrial(close_force=None, shake_amplitude=0.02, shake_angle_deg=10.0)
NOW = MujocoTrial()


def main() -> None:
    p = parser(__doc__)
    p.add_argument("--n", type=int, default=60)
    p.add_argument("--names", default="gz_door_handle,gz_saucepan")
    p.add_argument("--density", type=float, default=1000.0, help="kg/m^3 for the masses (ACRONYM's: 150)")
    args = p.parse_args()
    header("own trials: planned franka grasps, the MuJoCo trial before and now")
    rows = []
    for name in [n for n in args.names.split(",") if n]:
        path = args.meshes / f"{name}.ply"
        if not path.exists():
            print(f"skipped: {path} is not here")
            continue
        mesh = load_mesh(path)
        plan = plan_robot_grasps(mesh, args.n, "franka", 0.5, rng=np.random.default_rng(0)).grasps
        if len(plan) == 0:
            print(f"{name}: no grasps planned")
            continue
        start = time.perf_counter()
        before = simulate_grasps(mesh, plan.pose, "franka", 0.5, rng=np.random.default_rng(0),
                                 trial=replace(BEFORE, density=args.density))  # fmt: skip
        now = simulate_grasps(mesh, plan.pose, "franka", 0.5, rng=np.random.default_rng(0),
                              trial=replace(NOW, density=args.density))  # fmt: skip
        took = time.perf_counter() - start
        robust = plan.robust_quality
        rows.append([
            name, str(len(plan)), f"{before.passed.mean():.2f}", f"{now.passed.mean():.2f}",
            f"{(before.passed == now.passed).mean():.2f}", f"{auc(robust, before.passed):.2f}",
            f"{auc(robust, now.passed):.2f}", f"{robust.mean():.2f}", f"{took:.0f}",
        ])  # fmt: skip
    head = ["mesh", "grasps", "pass before", "pass now", "alike", "AUC robust (before)", "AUC robust (now)"]
    table(rows, [*head, "robust mean", "s"])


if __name__ == "__main__":
    main()
