"""The physics trial: shake-test cost per grasp, pass rates of planned grasps, and the baseline of issue 11.

1. Convex decomposition per demo catalog object (cold, then cached): time and hull count.
2. plan_robot_grasps(obj, 20, franka, mu 0.5) per catalog object, each grasp shake-tested (ShakeTest
   defaults): pass rate per object; cost per grasp (median over all of them, about 140); how well pass/fail
   is predicted by `quality` and by `robust_quality` (ROC AUC and point-biserial r, pooled and per object).
3. The baseline transfer is measured against: time to 20 simulation-verified grasps by planning on the query
   in rounds of 20 and simulating each round until 20 have passed (at most 8 rounds), per object, with the
   decomposition already cached (its cold cost is in 1).

    .venv/bin/python bench/bench_simulation.py [--per-object 20] [--target 20]
"""

from __future__ import annotations

import time

import _common  # noqa: F401  (first: it imports gtp before numpy)
import numpy as np
from _common import header, load_line, parser, table
from scipy.stats import mannwhitneyu, pointbiserialr

from gtp.catalog import demo_catalog
from gtp.gripper import FRANKA
from gtp.poses import CollisionChecker
from gtp.rays import RayCaster
from gtp.robot_grasps import plan_robot_grasps
from gtp.simulation import ShakeTest, convex_decomposition, simulate_grasps

MU = 0.5
MAX_ROUNDS = 8


def auc(score: np.ndarray, passed: np.ndarray) -> float:
    """ROC AUC of a score for pass against fail (NaN when one class is empty)."""
    if passed.all() or not passed.any():
        return float("nan")
    u = mannwhitneyu(score[passed], score[~passed]).statistic
    return float(u / (passed.sum() * (~passed).sum()))


def biserial(score: np.ndarray, passed: np.ndarray) -> float:
    if passed.all() or not passed.any():
        return float("nan")
    return float(pointbiserialr(passed.astype(float), score)[0])


def bench_decomposition(catalog) -> None:
    rows = []
    for obj in catalog:
        start = time.perf_counter()
        path, cached = convex_decomposition(obj.mesh)
        seconds = time.perf_counter() - start
        hulls = sum(line.startswith("o ") for line in path.read_text().splitlines())
        rows.append([obj.name, f"{seconds:.2f}", "cache" if cached else "cold", str(hulls)])
    table(rows, ["object", "seconds", "from", "hulls"])


def bench_pass_rates(catalog, per_object: int) -> None:
    rows, seconds, pooled = [], [], {"passed": [], "quality": [], "robust": []}
    for i, obj in enumerate(catalog):
        plan = plan_robot_grasps(obj.mesh, per_object, FRANKA, MU, rng=np.random.default_rng(100 + i))
        grasps = plan.grasps
        result = simulate_grasps(obj.mesh, grasps.pose, FRANKA, MU, rng=np.random.default_rng(i))
        seconds.append(result.seconds)
        passed, quality, robust = result.passed, grasps.grasps.quality, grasps.robust_quality
        pooled["passed"].append(passed)
        pooled["quality"].append(quality)
        pooled["robust"].append(robust)
        slip = result.slip[result.closed]
        rows.append(
            [
                obj.name, str(len(grasps)), f"{passed.mean():.2f}", f"{result.closed.mean():.2f}",
                f"{np.median(slip) * 1e3:.1f}" if len(slip) else "-",
                f"{auc(quality, passed):.2f}", f"{auc(robust, passed):.2f}",
                f"{np.median(result.seconds) * 1e3:.0f}",
            ]
        )  # fmt: skip
    table(rows, ["object", "grasps", "pass", "closed", "slip mm", "AUC q", "AUC rq", "ms/grasp"])
    passed = np.concatenate(pooled["passed"])
    cost = np.concatenate(seconds)
    print(
        f"cost per grasp: median {np.median(cost) * 1e3:.0f} ms over {len(cost)} grasps "
        f"(p10 {np.percentile(cost, 10) * 1e3:.0f}, p90 {np.percentile(cost, 90) * 1e3:.0f} ms)"
    )
    print(f"pooled pass rate {passed.mean():.3f} ({int(passed.sum())}/{len(passed)})")
    for name in ("quality", "robust"):
        score = np.concatenate(pooled[name])
        label = "quality" if name == "quality" else "robust_quality"
        print(
            f"  pass vs {label}: AUC {auc(score, passed):.3f}, point-biserial r {biserial(score, passed):.3f}"
        )


def time_to_verified(obj, target: int, seed: int) -> tuple[float, int, int, int]:
    """(seconds, passed, simulated, rounds) planning `target` per round and simulating until target pass."""
    start = time.perf_counter()
    caster, checker = RayCaster(obj.mesh), CollisionChecker(obj.mesh)
    passed = simulated = rounds = 0
    rng = np.random.default_rng(seed)
    while passed < target and rounds < MAX_ROUNDS:
        rounds += 1
        plan = plan_robot_grasps(obj.mesh, target, FRANKA, MU, rng=rng, caster=caster, checker=checker)
        if len(plan.grasps) == 0:
            break
        result = simulate_grasps(obj.mesh, plan.grasps.pose, FRANKA, MU, rng=rng)
        passed += int(result.passed.sum())
        simulated += len(result)
    return time.perf_counter() - start, passed, simulated, rounds


def bench_time_to_verified(catalog, target: int) -> None:
    rows, times = [], []
    for i, obj in enumerate(catalog):
        seconds, passed, simulated, rounds = time_to_verified(obj, target, 500 + i)
        times.append(seconds)
        done = "" if passed >= target else f" (only {passed})"
        rows.append([obj.name, f"{seconds:.1f}{done}", str(simulated), str(rounds)])
    table(rows, ["object", f"s to {target} verified", "simulated", "rounds"])
    print(f"median {np.median(times):.1f} s, max {np.max(times):.1f} s per object")


def main() -> int:
    p = parser(__doc__)
    p.add_argument("--per-object", type=int, default=20)
    p.add_argument("--target", type=int, default=20)
    args = p.parse_args()
    header("physics trial (PyBullet shake test)")
    print(f"ShakeTest defaults: {ShakeTest()}")
    catalog = demo_catalog()
    print("== convex decomposition (cached by sha256 after the first run)")
    bench_decomposition(catalog)
    print(f"== {args.per_object} planned franka grasps per object, shake-tested (mu {MU})")
    bench_pass_rates(catalog, args.per_object)
    print(f"== time to {args.target} simulation-verified grasps by planning + simulating on the query")
    bench_time_to_verified(catalog, args.target)
    print(load_line("load at end"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
