"""Does grasp knowledge pay? Issue 11's closing experiment, on the demo catalog with simulated outcomes.

1. Store the demo catalog (robotiq-2f85, mu 0.5, --grasps-per-part per part) in a fresh SQLite database
   and shake-test every stored grasp (service.simulate.simulate_object: outcomes in the database).
2. Each object in turn is the query, leave-one-out (exclude_object_ids=[its id]):
   - top-20 of the transfer ranked by predicted_success, top-20 ranked by quality,
   - top-20 planned directly on the query (plan_robot_grasps, its own order: best robust quality first),
   each checked by a FRESH shake test on the query (another rng seed than the stored trials).
   Per object and pooled: the simulated success rate of each top-20. Also how often the best-predicted
   grasp (and the top-20's grasps) came from another category than the query's.
3. Simulation cost per grasp, and the product's ratio: seconds to 20 simulation-verified grasps by
   transfer (transfer time + simulating the returned grasps in predicted order until 20 pass) against
   planning on the query in rounds of 20 and simulating in robust order until 20 pass.

The shake test (--test) is chosen before the experiment, from the simulator's behaviour on planned grasps
alone (--calibrate prints it): see CHOSEN below. `--test default` runs the ShakeTest defaults.

    .venv/bin/python bench/bench_knowledge.py --calibrate
    .venv/bin/python bench/bench_knowledge.py [--test chosen|default] [--grasps-per-part 32] [--top 20]
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from _common import header, load_line, parser, table

from gtp.catalog import demo_catalog
from gtp.gripper import ROBOTIQ_2F85
from gtp.poses import CollisionChecker
from gtp.rays import RayCaster
from gtp.robot_grasps import plan_robot_grasps
from gtp.simulation import ShakeTest, simulate_grasps

MU = 0.5
GRIPPER = ROBOTIQ_2F85
# The harder protocol, chosen with --calibrate (12 planned robotiq grasps per catalog object, seeds 900+i)
# before any transfer was run, by this rule: the mildest candidate under which planned grasps fail at
# least one time in five pooled (pass rate < 0.8), so that an outcome can tell grasps apart. Measured:
# defaults (235 N) 0.75 but all of it one object (every ring band grasp fails, the rest all pass: the
# stiff grip throws a 3 mm band out, an artefact rather than a grasp property); 40 N and 20 N exact 1.00;
# 10 N 0.86 (only the bottle fails, every grasp of it); 20 N with 3 mm / 3 degree noise 0.99, with 5 mm / 5
# degrees 0.94; 20 N with 10 mm / 10 degrees 0.65, failures spread over every object. So: the Robotiq's
# lowest rated grip force (20 N, its manual's range is 20-235 N) and execution noise of 10 mm and 10
# degrees (std, per trial): a loosely calibrated cell, where which grasp tolerates error is what matters.
CHOSEN = ShakeTest(close_force=20.0, pose_noise_m=0.01, pose_noise_deg=10.0)


def _noisy(force: float, metres: float, degrees: float) -> ShakeTest:
    return ShakeTest(close_force=force, pose_noise_m=metres, pose_noise_deg=degrees)


CALIBRATION = {
    "default": ShakeTest(),
    "40N": ShakeTest(close_force=40.0),
    "20N": ShakeTest(close_force=20.0),
    "10N": ShakeTest(close_force=10.0),
    "20N 3mm 3deg": _noisy(20.0, 0.003, 3.0),
    "20N 5mm 5deg": _noisy(20.0, 0.005, 5.0),
    "20N 10mm 10deg": CHOSEN,
}
BATCH = 4  # grasps simulated at a time while counting up to the target
MAX_ROUNDS = 8


def calibrate(catalog) -> None:
    """Pass rates of 12 planned grasps per object under each candidate protocol (no transfer involved)."""
    plans = [
        plan_robot_grasps(o.mesh, 12, GRIPPER, MU, rng=np.random.default_rng(900 + i)).grasps.pose
        for i, o in enumerate(catalog)
    ]
    rows = []
    for label, test in CALIBRATION.items():
        rates = [
            simulate_grasps(o.mesh, p, GRIPPER, MU, rng=np.random.default_rng(7), test=test).passed.mean()
            for o, p in zip(catalog, plans, strict=True)
        ]
        rows.append([label, *(f"{r:.2f}" for r in rates), f"{np.mean(rates):.2f}"])
    table(rows, ["protocol", *(o.name for o in catalog), "pooled"])


@dataclass
class Query:
    """One leave-one-out query: its name, category, stored id and cleaned mesh."""

    name: str
    category: str
    object_id: int
    mesh: object
    rates: dict[str, float] = field(default_factory=dict)


def build_database(folder: Path, grasps_per_part: int, test: ShakeTest):  # -> (Service, [Query], cost)
    from service.settings import Settings
    from service.simulate import simulate_object
    from service.store.migrate import upgrade
    from service.usecases import Service, export_ply, load_demo, read_mesh

    url = f"sqlite:///{folder / 'knowledge.db'}"
    upgrade(url)
    service = Service.from_settings(Settings(database_url=url, grasps_per_part=grasps_per_part))
    start = time.perf_counter()
    stored = load_demo(service, GRIPPER.name)
    print(f"stored {len(stored)} objects in {time.perf_counter() - start:.0f} s")
    queries, seconds, simulated, passed = [], 0.0, 0, 0
    for item, obj in zip(stored, demo_catalog(), strict=True):
        summary = simulate_object(service, item.row.id, mu=MU, test=test)
        seconds += summary.seconds
        simulated += summary.simulated
        passed += summary.passed
        mesh = read_mesh(service, export_ply(obj.mesh), "ply").mesh
        queries.append(Query(obj.name, obj.category, item.row.id, mesh))
        print(
            f"  {obj.name}: {summary.passed}/{summary.simulated} stored grasps held ({summary.seconds:.0f} s)"
        )
    print(f"stored trials: {passed}/{simulated} held, {seconds / simulated * 1e3:.0f} ms per grasp all in")
    return service, queries, seconds / simulated


def fresh(query: Query, poses: np.ndarray, test: ShakeTest, seed: int) -> np.ndarray:
    """(k,) bool passed of a fresh trial of the poses on the query (its own rng seed)."""
    if len(poses) == 0:
        return np.zeros(0, dtype=bool)
    rng = np.random.default_rng([1000, seed])
    return simulate_grasps(query.mesh, poses, GRIPPER, MU, rng=rng, test=test).passed


def top_sets(service, query: Query, top: int, seed: int):  # -> dict of name -> (poses, outcome)
    from service.transfer import transfer_mesh

    common = dict(max_grasps=top, gripper=GRIPPER.name, mu=MU, exclude_object_ids=[query.object_id])
    by_predicted = transfer_mesh(service, query.mesh, rank_by="predicted_success", **common)
    by_quality = transfer_mesh(service, query.mesh, rank_by="quality", **common)
    planned = plan_robot_grasps(query.mesh, top, GRIPPER, MU, rng=np.random.default_rng(300 + seed))
    return {
        "predicted": by_predicted,
        "quality": by_quality,
        "planned": planned.grasps,
    }


def until_verified(query: Query, poses: np.ndarray, target: int, test: ShakeTest, rng) -> tuple[int, int]:
    """(passed, simulated): simulate the poses in order, BATCH at a time, until target pass."""
    passed = simulated = 0
    for start in range(0, len(poses), BATCH):
        if passed >= target:
            break
        chunk = poses[start : start + BATCH]
        passed += int(simulate_grasps(query.mesh, chunk, GRIPPER, MU, rng=rng, test=test).passed.sum())
        simulated += len(chunk)
    return passed, simulated


def time_by_transfer(
    service, query: Query, target: int, test: ShakeTest, seed: int
) -> tuple[float, int, int]:
    """(seconds, passed, simulated) to `target` verified grasps by transfer ranked by predicted success."""
    from service.transfer import transfer_mesh

    start = time.perf_counter()
    outcome = transfer_mesh(
        service, query.mesh, max_grasps=100, gripper=GRIPPER.name, mu=MU,
        exclude_object_ids=[query.object_id], rank_by="predicted_success",
    )  # fmt: skip
    passed, simulated = until_verified(query, outcome.pose, target, test, np.random.default_rng([2000, seed]))
    return time.perf_counter() - start, passed, simulated


def time_by_planning(query: Query, target: int, test: ShakeTest, seed: int) -> tuple[float, int, int]:
    """(seconds, passed, simulated) planning `target` per round on the query and simulating until target."""
    start = time.perf_counter()
    caster, checker = RayCaster(query.mesh), CollisionChecker(query.mesh)
    rng = np.random.default_rng([3000, seed])
    passed = simulated = 0
    for _ in range(MAX_ROUNDS):
        if passed >= target:
            break
        plan = plan_robot_grasps(query.mesh, target, GRIPPER, MU, rng=rng, caster=caster, checker=checker)
        if len(plan.grasps) == 0:
            break
        more, tried = until_verified(query, plan.grasps.pose, target - passed, test, rng)
        passed, simulated = passed + more, simulated + tried
    return time.perf_counter() - start, passed, simulated


def main() -> int:
    p = parser(__doc__)
    p.add_argument("--test", choices=["chosen", "default"], default="chosen")
    p.add_argument("--grasps-per-part", type=int, default=32)
    p.add_argument("--top", type=int, default=20)
    p.add_argument("--calibrate", action="store_true", help="only the protocol calibration on planned grasps")
    args = p.parse_args()
    header("grasp knowledge: simulated outcomes carried by transfer")
    catalog = demo_catalog()
    if args.calibrate:
        calibrate(catalog)
        return 0
    test = CHOSEN if args.test == "chosen" else ShakeTest()
    print(
        f"ShakeTest ({args.test}): {test}; gripper {GRIPPER.name} at {test.grip_force(GRIPPER):g} N, mu {MU}"
    )
    with tempfile.TemporaryDirectory() as folder:
        service, queries, cost = build_database(Path(folder), args.grasps_per_part, test)
        try:
            experiment(service, queries, test, args.top)
        finally:
            service.close()
    print(load_line("load at end"))
    return 0


def experiment(service, queries: list[Query], test: ShakeTest, top: int) -> None:
    rows, pooled, best_other, top_other, top_carried = (
        [],
        {"predicted": [], "quality": [], "planned": []},
        [],
        [],
        [],
    )
    for i, query in enumerate(queries):
        sets = top_sets(service, query, top, i)
        for name, found in sets.items():
            outcome = fresh(query, found.pose, test, i)
            pooled[name].append(outcome)
            query.rates[name] = float(outcome.mean()) if len(outcome) else float("nan")
        ranked = sets["predicted"]
        categories = list(ranked.source_category)
        best_other.append(
            categories[0] is not None and categories[0] != query.category if categories else False
        )
        top_other.append(np.mean([c is not None and c != query.category for c in categories]))
        top_carried.append(float(np.mean(ranked.source_trials > 0)) if len(ranked.source_trials) else 0.0)
        rows.append(
            [query.name, query.category, *(f"{query.rates[n]:.2f} ({len(sets[n].pose)})" for n in pooled),
             f"{top_carried[-1]:.2f}", str(categories[0] if categories else "-")]
        )  # fmt: skip
    table(rows, ["query", "category", "by predicted", "by quality", "planned", "tried src", "best from"])
    summary = {n: np.concatenate(v) for n, v in pooled.items()}
    print("pooled: " + ", ".join(f"{n} {v.mean():.3f} ({int(v.sum())}/{len(v)})" for n, v in summary.items()))
    print(
        f"best-predicted grasp from another category: {int(np.sum(best_other))} of {len(queries)} queries; "
        f"top-{top} by predicted from another category: {np.mean(top_other):.2f} on average"
    )
    verified(service, queries, test, top)


def verified(service, queries: list[Query], test: ShakeTest, target: int) -> None:
    rows, ratios, costs = [], [], []
    for i, query in enumerate(queries):
        t_tr, p_tr, s_tr = time_by_transfer(service, query, target, test, i)
        t_pl, p_pl, s_pl = time_by_planning(query, target, test, i)
        ratios.append(t_tr / t_pl)
        rows.append(
            [
                query.name,
                f"{t_tr:.1f}",
                f"{p_tr}/{s_tr}",
                f"{t_pl:.1f}",
                f"{p_pl}/{s_pl}",
                f"{t_tr / t_pl:.2f}",
            ]
        )
        costs.append((t_tr, t_pl))
    table(rows, ["query", "transfer s", "passed/sim", "planning s", "passed/sim", "ratio"])
    t_tr, t_pl = np.sum(costs, axis=0)
    print(
        f"time to {target} verified: transfer {t_tr:.1f} s, planning {t_pl:.1f} s in all; "
        f"ratio transfer/planning median {np.median(ratios):.2f}, total {t_tr / t_pl:.2f}"
    )


if __name__ == "__main__":
    raise SystemExit(main())
