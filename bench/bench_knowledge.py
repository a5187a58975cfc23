"""Does grasp knowledge pay? Issue 11's closing experiment, on the demo catalog with simulated outcomes.

1. Store the demo catalog (robotiq-2f85, mu 0.5, --grasps-per-part per part) in a SQLite database and
   shake-test every stored grasp --trials-per-grasp K times, each trial with its own seeded pose noise
   (service.app.simulate.simulate_object: K outcomes per grasp in the database). --database FILE keeps the
   database: an existing FILE is reused as it is (nothing stored or simulated again).
2. Queries, each answered by transfer_mesh (max_grasps --top, the service's defaults otherwise):
   - loo: each catalog object in turn, leave-one-out (exclude_object_ids=[its id]): in-sample, the
     catalog is what the protocol and the shake test were chosen on; with --siblings S the database also
     holds S stretched copies of every object (SIBLING_SCALES), each a query too, and a query excludes only
     itself: its category is then in the database (the demo catalog alone has one object per category);
   - held-out: the 7 shared meshes service.evaluation.split holds out (never used to tune anything),
     against the whole catalog; skipped with a message when --meshes is not there.
   For each query, three top-N sets: the transfer ranked by predicted_success, the same transfer ranked by
   quality, and N grasps planned directly on the query (plan_robot_grasps: it poses 2N candidates and
   keeps the N best by robust quality). Each grasp of each set is checked by --fresh-trials F fresh shake
   tests on the query, whose noise depends only on the pose (a grasp in two sets gets the same trials,
   simulated once) and never on the stored trials' seeds. Pooled fresh success per set with two standard
   errors: by trial (binomial, sqrt(p(1-p)/trials)) and by grasp (sd of the per-grasp rates / sqrt(grasps),
   the honest one: a grasp's F trials are not independent evidence about the ranking). Also how often the
   best-predicted grasp came from another category than the query's. With --prior learned (the service's
   default prior), transfer_mesh ranks by predicted_success over its pool (gtp.pipeline.POOL_CARRIED:
   the carried grasps and 40 grasps planned on the whole query, all rated by the learned model), and three
   more sets: the model's top N of 2N planned grasps ("planned, model"), the transfer's top N with the
   model as prior and the sources' outcomes counted, never pooled ("sources counted", the service before
   its pool), and the pool as this bench built it before the service did ("pooled, bench").
3. Simulation cost per trial, and the product's ratio: seconds to N simulation-verified grasps by
   transfer (transfer time + one trial of each returned grasp in predicted order until N pass) against
   planning on the query in rounds of N and simulating in robust order until N pass.

The shake test (--test) is chosen before the experiment, from the simulator's behaviour on planned grasps
alone (--calibrate prints it): see CHOSEN below, and ROBOT_FORCES / ROBOT_SHAKES for the candidates with
the robust model's execution error, ROBOT_NOISE (`--test robot`) chosen from them. `--test default` runs
the ShakeTest defaults (no pose noise: only K = 1 then).

    .venv/bin/python bench/bench_knowledge.py --calibrate [--candidates "robot"]
    .venv/bin/python bench/bench_knowledge.py [--queries loo,held-out] [--trials-per-grasp 5]
        [--fresh-trials 5] [--test chosen|robot|default] [--grasps-per-part 32] [--top 20] [--database FILE]
        [--siblings 2]
"""

from __future__ import annotations

import csv
import hashlib
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import SimpleNamespace

import _common  # noqa: F401  (first: it imports gtp before numpy)
import numpy as np
from _common import header, load_line, meshes_present, parser, skip, table

from gtp.catalog import demo_catalog
from gtp.gripper import ROBOTIQ_2F85
from gtp.knowledge import predicted_success
from gtp.outcome import PLANNED
from gtp.pipeline import MIN_GRASPS_PER_PART, TransferRequest
from gtp.poses import CollisionChecker
from gtp.rays import RayCaster
from gtp.robot_grasps import plan_robot_grasps
from gtp.robust import RobustModel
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
# Those rotations turn about the flange (ShakeTest.pose_noise_pivot 0), 13 cm behind the robotiq's grasp
# centre: 10 degrees there move the centre by 23 mm per lateral axis, about 25 mm with the 10 mm shift.
CHOSEN = ShakeTest(close_force=20.0, pose_noise_m=0.01, pose_noise_deg=10.0)


def _noisy(force: float, metres: float, degrees: float) -> ShakeTest:
    return ShakeTest(close_force=force, pose_noise_m=metres, pose_noise_deg=degrees)


def robot_noise(force: float, **shake: float) -> ShakeTest:
    """The shake test at `force` N with the execution error robust quality is scored for: RobustModel's
    translation and rotation sigmas, the rotation about the grasp centre as RobustModel turns it (not the
    flange, which at 13 cm from the centre would add about 7 mm of shift). Friction noise (its mu_sigma) has
    no counterpart in the shake test."""
    model = RobustModel()
    return ShakeTest(
        close_force=force,
        pose_noise_m=model.translation_sigma,
        pose_noise_deg=float(np.rad2deg(model.rotation_sigma)),
        pose_noise_pivot=GRIPPER.centre_depth,
        **shake,
    )


# Candidate grip forces for the robot-noise protocol (pose noise fixed at RobustModel's), chosen before
# any result: the Robotiq's rated minimum and below it, since 20 N with 3 mm / 3 degrees of flange noise
# already passed 0.99 of planned grasps.
ROBOT_FORCES = (20.0, 10.0, 5.0, 3.0, 2.0)
# Second round, listed after the force round and before any ranking result: no force gave a pass rate that
# depends on the grasp (only 2 N came near 0.5, by whole objects failing: mass, not grasp). So the Robotiq's
# rated minimum, 20 N, with a harder shake: faster (the peak accelerations grow with f^2) or wider in angle.
ROBOT_SHAKES = {
    "3Hz": {"shake_frequency": 3.0},
    "4Hz": {"shake_frequency": 4.0},
    "5Hz": {"shake_frequency": 5.0},
    "4Hz 30deg": {"shake_frequency": 4.0, "shake_angle_deg": 30.0},
}
# Outcome (bench/README.md has the table). Planned grasps pass 0.99 at 20 N, 0.85 at 10, 5 and 3 N (every
# bottle grasp fails, the rest hold but one lightbulb grasp), 0.52 at 2 N; 3-5 Hz and 30 degrees at 20 N
# give 0.99 or 0.83-0.85 the same way. By the rule fixed beforehand (pooled pass rate closest to 0.5) that
# is 2 N, a tenth of the Robotiq's rated minimum, and its failures are mostly whole objects (bottle,
# extender, lightbulb 0.00, the rest 0.67-1.00): too heavy for the grip, not a grasp property. It is run
# as the rule chose it, with that reservation.
ROBOT_NOISE = robot_noise(2.0)


CALIBRATION = {
    "default": ShakeTest(),
    "40N": ShakeTest(close_force=40.0),
    "20N": ShakeTest(close_force=20.0),
    "10N": ShakeTest(close_force=10.0),
    "20N 3mm 3deg": _noisy(20.0, 0.003, 3.0),
    "20N 5mm 5deg": _noisy(20.0, 0.005, 5.0),
    "20N 10mm 10deg": CHOSEN,
    **{f"{f:g}N robot": robot_noise(f) for f in ROBOT_FORCES},
    **{f"20N robot {label}": robot_noise(20.0, **shake) for label, shake in ROBOT_SHAKES.items()},
}
BATCH = 4  # grasps simulated at a time while counting up to the target
MAX_ROUNDS = 8


def calibrate(catalog, only: str = "") -> None:
    """Pass rates of 12 planned grasps per object under each candidate protocol (no transfer involved);
    only the candidates whose label contains `only`."""
    plans = [
        plan_robot_grasps(o.mesh, 12, GRIPPER, MU, rng=np.random.default_rng(900 + i)).grasps.pose
        for i, o in enumerate(catalog)
    ]
    rows = []
    for label, test in CALIBRATION.items():
        if only not in label:
            continue
        rates = [
            simulate_grasps(o.mesh, p, GRIPPER, MU, rng=np.random.default_rng(7), test=test).passed.mean()
            for o, p in zip(catalog, plans, strict=True)
        ]
        rows.append([label, *(f"{r:.2f}" for r in rates), f"{np.mean(rates):.2f}"])
    table(rows, ["protocol", *(o.name for o in catalog), "pooled"])


@dataclass
class Query:
    """One query: its name, category, cleaned mesh and the stored objects its transfer excludes."""

    name: str
    category: str
    mesh: object
    exclude: list[int]
    rates: dict[str, float] = field(default_factory=dict)


# --siblings: each catalog object is also stored stretched by these factors along x, y, z (fixed before any
# run, not tuned): the same category at another size, so that a leave-one-out query (which excludes only
# its own object) finds its category in the database. Tests whether outcomes carry to near-identical objects.
SIBLING_SCALES = ((1.08, 1.08, 0.92), (0.93, 0.93, 1.08), (1.0, 0.9, 1.06))


def siblings(count: int) -> list[tuple[str, str, object]]:
    """(name, category, mesh) of the first `count` stretched copies of every catalog object."""
    out = []
    for o in demo_catalog():
        for j, factors in enumerate(SIBLING_SCALES[:count]):
            mesh = o.mesh.copy()
            mesh.apply_transform(np.diag([*factors, 1.0]))
            out.append((f"{o.name} sibling {j + 1}", o.category, mesh))
    return out


def build_database(
    path: Path,
    grasps_per_part: int,
    test: ShakeTest,
    trials: int,
    sibling_count: int = 0,
    prior: str = "robust_quality",
):  # -> (Service, ids)
    """The demo catalog (and sibling_count stretched copies of each object) stored in the SQLite file at
    path with `trials` shake tests per grasp; an existing file is reused when its sidecar says it was built
    with the same settings. (Service, {name: id}); the service's GTP_PRIOR is `prior`."""
    import json

    from service.app.simulate import simulate_object
    from service.app.usecases import Service, export_ply, load_demo, store_upload
    from service.settings import Settings
    from service.store.migrate import upgrade

    built_with = {"grasps_per_part": grasps_per_part, "test": repr(test), "trials": trials}
    if sibling_count:
        built_with["siblings"] = sibling_count
    sidecar = path.with_suffix(".json")
    reuse = path.exists()
    if reuse and (not sidecar.exists() or json.loads(sidecar.read_text()) != built_with):
        raise SystemExit(f"{path} was built with other settings than {built_with}; give another --database")
    url = f"sqlite:///{path}"
    upgrade(url)
    service = Service.from_settings(
        Settings(database_url=url, grasps_per_part=grasps_per_part, prior=prior)  # type: ignore[arg-type]
    )
    start = time.perf_counter()
    stored = load_demo(service, GRIPPER.name)
    ids = {obj.name: item.row.id for item, obj in zip(stored, demo_catalog(), strict=True)}
    for name, category, mesh in siblings(sibling_count):
        done, _ = store_upload(
            service, export_ply(mesh), "ply", name=name, category=category,
            grasps_per_part=grasps_per_part, mu=MU, gripper=GRIPPER.name,
        )  # fmt: skip
        ids[name] = done.row.id
    if reuse:
        print(f"reused {path} ({built_with})")
        return service, ids
    print(f"stored {len(ids)} objects in {time.perf_counter() - start:.0f} s")
    seconds, grasps, runs, passed = 0.0, 0, 0, 0
    for name, object_id in ids.items():
        summary = simulate_object(service, object_id, mu=MU, test=test, trials=trials)
        seconds, grasps = seconds + summary.seconds, grasps + summary.simulated
        runs, passed = runs + summary.trials, passed + summary.passed
        print(
            f"  {name}: {summary.passed}/{summary.trials} trials held, {summary.simulated} grasps x "
            f"{trials} ({summary.seconds:.0f} s)"
        )
    print(
        f"stored trials: {passed}/{runs} held ({grasps} grasps x {trials}); {seconds / runs * 1e3:.0f} ms "
        f"per trial all in (decomposition included), {seconds / grasps:.2f} s per grasp"
    )
    spread(service, list(ids.values()), trials)
    sidecar.write_text(json.dumps(built_with))
    return service, ids


def spread(service, object_ids: list[int], trials: int) -> None:
    """How the stored grasps' successes spread over 0..K: whether the knowledge tells grasps apart."""
    from service.store import repositories

    with service.db.read() as session:
        grasp_ids = [int(g) for o in object_ids for g in repositories.object_grasps(session, o).ids]
        counts = repositories.outcome_counts(session, grasp_ids)
    held = np.array([s for n, s in counts.values() if n == trials], dtype=np.int64)
    share = np.bincount(held, minlength=trials + 1) / max(len(held), 1)
    print("stored grasps by successes of " + str(trials) + ": " + ", ".join(
        f"{k}: {v:.2f}" for k, v in enumerate(share)
    ))  # fmt: skip


def loo_queries(service, ids: dict[str, int], sibling_count: int = 0) -> list[Query]:
    """The catalog objects, and their stored siblings, as leave-one-out queries (each excludes only its own
    stored object)."""
    from service.app.usecases import export_ply, read_mesh

    objects = [(o.name, o.category, o.mesh) for o in demo_catalog()] + siblings(sibling_count)
    return [
        Query(name, category, read_mesh(service, export_ply(mesh), "ply").mesh, [ids[name]])
        for name, category, mesh in objects
    ]


def held_out_queries(service, folder: Path) -> list[Query] | None:
    """The held-out shared meshes (service.evaluation.split) as queries against the whole catalog; None
    when the folder is absent."""
    from service.app.usecases import read_mesh
    from service.evaluation.split import HELD_OUT_MESHES

    if not meshes_present(folder):
        skip("the held-out queries", folder)
        return None
    with (folder / "MANIFEST.tsv").open() as handle:
        category = {row["name"]: row["category"] for row in csv.DictReader(handle, delimiter="\t")}
    return [
        Query(name, category[name], read_mesh(service, (folder / f"{name}.ply").read_bytes(), "ply").mesh, [])
        for name in HELD_OUT_MESHES
    ]


def pose_key(pose: np.ndarray) -> int:
    """A 56-bit key of a pose (rounded to a nanometre): a pose's fresh trials depend on it alone."""
    digest = hashlib.sha256(np.round(np.asarray(pose, dtype=np.float64), 9).tobytes()).digest()
    return int.from_bytes(digest[:7], "little")


class Fresh:
    """Fresh shake tests on one query, F per pose, each pose simulated once however many sets hold it."""

    def __init__(self, query: Query, test: ShakeTest, trials: int):
        self.query, self.test, self.trials = query, test, trials
        self.cache: dict[int, np.ndarray] = {}
        self.seconds, self.runs = 0.0, 0

    def __call__(self, poses: np.ndarray) -> np.ndarray:
        """(k, F) bool passed of the poses' fresh trials."""
        from gtp.simulation import repeat_trials

        keys = [pose_key(p) for p in poses]
        todo = [i for i, k in enumerate(keys) if k not in self.cache]
        todo = [i for j, i in enumerate(todo) if keys[i] not in {keys[t] for t in todo[:j]}]
        if todo:
            todo_keys = [keys[i] for i in todo]
            repeated, rngs = repeat_trials(poses[todo], todo_keys, self.trials, (1000,))
            result = simulate_grasps(self.query.mesh, repeated, GRIPPER, MU, rng=rngs, test=self.test)
            self.seconds, self.runs = self.seconds + float(result.seconds.sum()), self.runs + len(result)
            for n, key in enumerate(todo_keys):
                self.cache[key] = result.passed[n * self.trials : (n + 1) * self.trials]
        return np.array([self.cache[k] for k in keys], dtype=bool).reshape(len(poses), self.trials)


def top_sets(
    service, query: Query, top: int, seed: int, per_part: int, prior, model=None
):  # -> dict of name -> found grasps (prior: a float, a function of the found grasps, or None)
    from service.app.transfers import transfer_mesh

    common = TransferRequest(
        max_grasps=top, gripper=GRIPPER, mu=MU, exclude_object_ids=query.exclude, min_grasps_per_part=per_part
    )
    by_predicted = transfer_mesh(
        service, query.mesh, replace(common, rank_by="predicted_success", prior=prior)
    )
    by_quality = transfer_mesh(service, query.mesh, replace(common, rank_by="quality"))
    planned = plan_robot_grasps(query.mesh, top, GRIPPER, MU, rng=np.random.default_rng(300 + seed))
    sets = {"predicted": by_predicted, "quality": by_quality, "planned": planned.grasps}
    if model is not None:
        # What the model does for planning alone: its top N of 2N planned grasps (seeded as `planned`).
        more = plan_robot_grasps(
            query.mesh, 2 * top, GRIPPER, MU, rng=np.random.default_rng(300 + seed)
        ).grasps
        order = np.argsort(-model(more), kind="stable")[:top]
        sets["planned, model"] = more.take(order)
        # The service's ranking before its pool: the transfer's top N by predicted success with the model
        # as prior and the sources' outcomes counted too (a prior given as a function is never pooled).
        sets["sources counted"] = transfer_mesh(
            service, query.mesh, replace(common, rank_by="predicted_success", prior=model, source_weight=1.0)
        )
        # The pool as this bench built it before the service did (the seventh set): the N best by the model
        # alone of the transfer's 5N best (model alone) and the same 2N planned grasps as above.
        by_model = transfer_mesh(service, query.mesh, replace(
            common, rank_by="predicted_success", prior=model, source_weight=0.0, max_grasps=5 * top
        ))  # fmt: skip
        none = np.zeros(len(more))
        planned_predicted = predicted_success(more.robust_quality, none, none, none, model(more))
        predicted = np.concatenate([by_model.predicted_success, planned_predicted])
        order = np.argsort(-predicted, kind="stable")[:top]
        sets["pooled, bench"] = SimpleNamespace(pose=np.concatenate([by_model.pose, more.pose])[order])
    return sets


def model_score(service, query: Query):  # -> a scorer of posed grasps, or None
    """The service's success model of the stored trials of every object the query does not exclude
    (service.app.success_model, what transfer_mesh's learned prior uses), as a scorer of posed grasps."""
    from gtp.simulation import mass_properties
    from service.app.success_model import query_prior

    with service.db.read() as session:
        model = service.models.model(session, query.exclude)
    return None if model is None else query_prior(model, mass_properties(query.mesh), GRIPPER)


def pooled(outcomes: list[np.ndarray]) -> tuple[float, float, float, int, int]:
    """(rate, SE by trial, SE by grasp, trials, grasps) of (k_i, F) bool fresh outcomes pooled."""
    each = np.concatenate([o.reshape(len(o), -1) for o in outcomes])
    rate, per_grasp = float(each.mean()), each.mean(axis=1)
    by_trial = float(np.sqrt(rate * (1 - rate) / each.size))
    by_grasp = float(per_grasp.std(ddof=1) / np.sqrt(len(per_grasp))) if len(per_grasp) > 1 else np.nan
    return rate, by_trial, by_grasp, int(each.size), len(per_grasp)


def until_verified(query: Query, poses: np.ndarray, target: int, test: ShakeTest, rng):
    """(passed, simulated, sim seconds): one trial each of the poses in order, BATCH at a time, until target
    pass."""
    passed = simulated = 0
    seconds = 0.0
    for start in range(0, len(poses), BATCH):
        if passed >= target:
            break
        chunk = poses[start : start + BATCH]
        result = simulate_grasps(query.mesh, chunk, GRIPPER, MU, rng=rng, test=test)
        passed, simulated = passed + int(result.passed.sum()), simulated + len(chunk)
        seconds += result.timing_ms["total"] / 1e3
    return passed, simulated, seconds


def time_by_transfer(service, query: Query, target: int, test: ShakeTest, seed: int, per_part: int):
    """(seconds, sim seconds, passed, simulated) to `target` verified grasps by transfer, predicted order."""
    from service.app.transfers import transfer_mesh

    start = time.perf_counter()
    outcome = transfer_mesh(service, query.mesh, TransferRequest(
        max_grasps=100, gripper=GRIPPER, mu=MU, exclude_object_ids=query.exclude,
        rank_by="predicted_success", min_grasps_per_part=per_part,
    ))  # fmt: skip
    rng = np.random.default_rng([2000, seed])
    passed, simulated, sim = until_verified(query, outcome.pose, target, test, rng)
    return time.perf_counter() - start, sim, passed, simulated


def time_by_planning(query: Query, target: int, test: ShakeTest, seed: int):
    """(seconds, sim seconds, passed, simulated) planning `target` per round and simulating until target."""
    start = time.perf_counter()
    caster, checker = RayCaster(query.mesh), CollisionChecker(query.mesh)
    rng = np.random.default_rng([3000, seed])
    passed = simulated = 0
    sim = 0.0
    for _ in range(MAX_ROUNDS):
        if passed >= target:
            break
        plan = plan_robot_grasps(query.mesh, target, GRIPPER, MU, rng=rng, caster=caster, checker=checker)
        if len(plan.grasps) == 0:
            break
        more, tried, seconds = until_verified(query, plan.grasps.pose, target - passed, test, rng)
        passed, simulated, sim = passed + more, simulated + tried, sim + seconds
    return time.perf_counter() - start, sim, passed, simulated


def main() -> int:
    p = parser(__doc__)
    p.add_argument("--test", choices=["chosen", "robot", "default"], default="chosen")
    p.add_argument("--grasps-per-part", type=int, default=32)
    p.add_argument("--top", type=int, default=20)
    p.add_argument("--trials-per-grasp", type=int, default=5, help="stored shake tests per grasp (K)")
    p.add_argument("--fresh-trials", type=int, default=5, help="fresh shake tests per checked grasp (F)")
    p.add_argument("--queries", default="loo,held-out", help="comma-separated: loo, held-out")
    p.add_argument("--database", type=Path, help="SQLite file to build, or reuse when it exists")
    p.add_argument(
        "--siblings", type=int, default=0, choices=range(len(SIBLING_SCALES) + 1),
        help="also store this many stretched copies of each catalog object (SIBLING_SCALES)",
    )  # fmt: skip
    p.add_argument(
        "--per-part", type=int, default=MIN_GRASPS_PER_PART,
        help="transfer's min_grasps_per_part: each query part's best this many are kept in a top set "
        f"(default {MIN_GRASPS_PER_PART}, the service's; 0 ranks the whole transfer by its score alone)",
    )  # fmt: skip
    p.add_argument(
        "--prior", choices=["robust", "pooled", "learned"], default="robust",
        help="prior mean of predicted success: each grasp's robust quality on the query "
        "(GTP_PRIOR=robust_quality), "
        "the pooled success rate of the database's stored trials (empirical Bayes), or a "
        "gtp.knowledge.SuccessModel fitted to the stored trials of every object the query does not exclude "
        "(the service's GTP_PRIOR=learned; adds two sets: the model's top of 2N planned grasps, and the "
        "top of the transfer's 5N and those 2N by predicted success)",
    )  # fmt: skip
    p.add_argument("--no-timing", action="store_true", help="skip the time to verified grasps")
    p.add_argument(
        "--own", action="store_true", help="also the no-transfer ceiling: each object's own stored grasps"
    )
    p.add_argument("--calibrate", action="store_true", help="only the protocol calibration on planned grasps")
    p.add_argument("--candidates", default="", help="--calibrate: only the candidates whose label has this")
    args = p.parse_args()
    header("grasp knowledge: simulated outcomes carried by transfer")
    if args.calibrate:
        calibrate(demo_catalog(), args.candidates)
        return 0
    test = {"chosen": CHOSEN, "robot": ROBOT_NOISE}.get(args.test, ShakeTest())
    if (
        test.pose_noise_m == 0
        and test.pose_noise_deg == 0
        and (args.trials_per_grasp, args.fresh_trials) != (1, 1)
    ):
        p.error("a noiseless shake test is deterministic: give --trials-per-grasp 1 --fresh-trials 1")
    print(
        f"ShakeTest ({args.test}): {test}; gripper {GRIPPER.name} at {test.grip_force(GRIPPER):g} N, "
        f"mu {MU}; K = {args.trials_per_grasp} stored trials per grasp, F = {args.fresh_trials} fresh "
        "trials per checked grasp"
    )
    with tempfile.TemporaryDirectory() as folder:
        path = args.database or Path(folder) / "knowledge.db"
        service, ids = build_database(
            path, args.grasps_per_part, test, args.trials_per_grasp, args.siblings,
            "learned" if args.prior == "learned" else "robust_quality",
        )  # fmt: skip
        try:
            if args.own:
                print("\n== own grasps, no transfer (in-sample)")
                own_ceiling(service, ids, test, args.top, args.fresh_trials)
            for which in [q for q in args.queries.split(",") if q]:
                queries = (
                    loo_queries(service, ids, args.siblings)
                    if which == "loo"
                    else held_out_queries(service, args.meshes)
                )
                if queries is None:
                    continue
                print(f"\n== {which} queries ({'in-sample' if which == 'loo' else 'held out'})")
                experiment(service, queries, test, args.top, args.fresh_trials, args.per_part, args.prior)
                if not args.no_timing:
                    verified(service, queries, test, args.top, args.per_part)
        finally:
            service.close()
    print(load_line("load at end"))
    return 0


def experiment(
    service, queries: list[Query], test: ShakeTest, top: int, fresh_trials: int, per_part: int,
    prior: str = "robust",
) -> None:  # fmt: skip
    learned = ("planned, model", "sources counted", "pooled, bench") if prior == "learned" else ()
    names = ("predicted", "quality", "planned", *learned)
    rows, outcomes = [], {n: [] for n in names}
    best_other, top_other, seconds, runs, seen = [], [], 0.0, 0, {}
    per_object = stored_counts(service)
    base = object_rates(per_object)
    prior_mean = pooled_rate(per_object) if prior == "pooled" else None
    if prior_mean is not None:
        print(f"prior mean of predicted success: the stored trials' pooled success rate {prior_mean:.3f}")
    if prior == "learned":
        print("prior mean of predicted success: the service's success model of the stored trials "
              "(GTP_PRIOR=learned), fitted per query without the objects it excludes")  # fmt: skip
    for i, query in enumerate(queries):
        model = model_score(service, query) if prior == "learned" else None
        sets = top_sets(service, query, top, i, per_part, prior_mean, model)
        fresh = Fresh(query, test, fresh_trials)
        for name in names:
            outcome = fresh(sets[name].pose)
            outcomes[name].append(outcome)
            query.rates[name] = float(outcome.mean()) if outcome.size else float("nan")
        for name in ("predicted", "quality"):
            seen.update(evidence_rows(sets[name], fresh(sets[name].pose), i, base))
        seconds, runs = seconds + fresh.seconds, runs + fresh.runs
        ranked = sets["predicted"]
        categories = list(ranked.source_category)
        other = [c is not None and c != query.category for c in categories]
        best_other.append(bool(other[0]) if other else False)
        top_other.append(float(np.mean(other)) if other else 0.0)
        shared = len({pose_key(p) for p in ranked.pose} & {pose_key(p) for p in sets["quality"].pose})
        tried = float(np.mean(ranked.source_trials > 0)) if len(ranked.pose) else 0.0
        own = float(np.mean(ranked.origin == PLANNED)) if len(ranked.pose) else 0.0
        rows.append(
            [query.name, query.category, *(f"{query.rates[n]:.2f} ({len(sets[n].pose)})" for n in names),
             str(shared), f"{tried:.2f}", f"{own:.2f}", str(categories[0] if categories else "-")]
        )  # fmt: skip
    columns = ["by predicted", "by quality", "planned", *learned]
    table(rows, ["query", "category", *columns, "shared", "tried src", "planned", "best from"])
    summary = {n: pooled(v) for n, v in outcomes.items()}
    for n, (rate, se_trial, se_grasp, trials, grasps) in summary.items():
        print(
            f"pooled {n:9s} {rate:.3f} +- {se_grasp:.3f} by grasp (+- {se_trial:.3f} by trial; "
            f"{grasps} grasps, {trials} trials)"
        )
    for other in names[1:]:
        diff = summary["predicted"][0] - summary[other][0]
        se = float(np.hypot(summary["predicted"][2], summary[other][2]))
        wins = sum(q.rates["predicted"] > q.rates[other] for q in queries)
        ties = sum(q.rates["predicted"] == q.rates[other] for q in queries)
        print(
            f"predicted - {other}: {diff:+.3f} +- {se:.3f} (by grasp, unpaired); higher on {wins}, "
            f"equal on {ties} of {len(queries)} queries"
        )
    print(
        f"best-predicted grasp from another category: {int(np.sum(best_other))} of {len(queries)} queries; "
        f"top-{top} by predicted from another category: {np.mean(top_other):.2f} on average"
    )
    print(f"fresh trials: {runs} simulated, {seconds / max(runs, 1) * 1e3:.0f} ms per trial (physics only)")
    report_evidence(np.array(list(seen.values())))


def evidence_rows(found, fresh: np.ndarray, query: int, base: dict[int, float]) -> dict:
    """{(query, pose key): [source trials, source successes, predicted, quality, robust quality, fresh rate,
    the source object's stored success rate, query]} of a top set's grasps whose source was tried."""
    rows = {}
    for i in np.flatnonzero(found.source_trials > 0):
        rows[(query, pose_key(found.pose[i]))] = [
            found.source_trials[i], found.source_successes[i], found.predicted_success[i],
            found.grasps.quality[i], found.robust_quality[i], fresh[i].mean(),
            base[int(found.source_part_id[i])], query,
        ]  # fmt: skip
    return rows


def stored_counts(service) -> list[tuple[set[int], int, int]]:
    """Per stored object: its part ids, and the trials and successes stored for all its grasps."""
    from service.store import repositories

    out = []
    with service.db.read() as session:
        for row in repositories.list_objects(session, limit=1_000_000, offset=0):
            grasps = repositories.object_grasps(session, row.id)
            counts = list(repositories.outcome_counts(session, grasps.ids.tolist()).values())
            trials, successes = (sum(c[i] for c in counts) for i in (0, 1))
            out.append(({int(p) for p in grasps.part_ids.tolist()}, trials, successes))
    return out


def object_rates(per_object: list[tuple[set[int], int, int]]) -> dict[int, float]:
    """{stored part id: the stored success rate of all its object's grasps} of stored_counts."""
    return {
        part: successes / trials if trials else float("nan")
        for parts, trials, successes in per_object
        for part in parts
    }


def pooled_rate(per_object: list[tuple[set[int], int, int]]) -> float:
    """The success rate of every stored trial in the database (successes / trials) of stored_counts."""
    return sum(s for _, _, s in per_object) / sum(t for _, t, _ in per_object)


def report_evidence(rows: np.ndarray) -> None:
    """Does what transfer carries predict the fresh result? Spearman rho of each score with the fresh rate
    over the checked grasps with tried sources, pooled and within each query (mean over queries), and the
    fresh rate by source rate. 'relative' is the source's rate minus its object's stored rate: the grasp's
    own share of it (a diagnostic of a possible model, not one the service uses)."""
    from scipy.stats import spearmanr

    if len(rows) < 3:
        return
    rate, fresh, query = rows[:, 1] / rows[:, 0], rows[:, 5], rows[:, 7]
    scores = {"source rate": rate, "relative": rate - rows[:, 6], "predicted": rows[:, 2],
              "quality": rows[:, 3], "robust q": rows[:, 4]}  # fmt: skip

    def within(v: np.ndarray) -> float:
        rhos = [spearmanr(v[query == q], fresh[query == q]).statistic for q in np.unique(query)]
        return float(np.nanmean(rhos))

    print(
        f"checked transferred grasps with tried sources: {len(rows)}; Spearman rho with the fresh rate, "
        "pooled / within query: "
        + ", ".join(f"{n} {spearmanr(v, fresh).statistic:+.2f} / {within(v):+.2f}" for n, v in scores.items())
    )
    bins = [(0.0, 0.5), (0.5, 0.7), (0.7, 0.9), (0.9, 1.01)]
    print("fresh rate by source success rate: " + ", ".join(
        f"[{lo:.1f}, {min(hi, 1):.1f}{']' if hi > 1 else ')'} {fresh[(rate >= lo) & (rate < hi)].mean():.2f}"
        f" ({int(((rate >= lo) & (rate < hi)).sum())})"
        for lo, hi in bins if ((rate >= lo) & (rate < hi)).any()
    ))  # fmt: skip


def own_ceiling(service, ids: dict[str, int], test: ShakeTest, top: int, fresh_trials: int) -> None:
    """What the stored outcomes are worth with no transfer at all: on each catalog object its own stored
    grasps, top-N by their success estimate against top-N by quality and by robust quality, checked by
    fresh trials on the object itself. Transfer by predicted success cannot beat the first, in reason."""
    import trimesh

    from gtp.knowledge import success_estimate
    from service.store import repositories

    names, rows = ("by estimate", "by quality", "by robust q"), []
    outcomes: dict[str, list[np.ndarray]] = {n: [] for n in names}
    for name, object_id in ids.items():
        with service.db.read() as session:
            mesh = trimesh.Trimesh(*repositories.object_mesh(session, object_id), process=False)
            grasps = repositories.object_grasps(session, object_id)
            counts = repositories.outcome_counts(session, grasps.ids.tolist())
        n, k = np.array([counts.get(int(g), (0, 0)) for g in grasps.ids]).reshape(-1, 2).T
        quality = grasps.grasps.quality
        keys = {
            "by estimate": success_estimate(n, k, grasps.robust_quality),
            "by quality": quality,
            "by robust q": grasps.robust_quality,
        }
        fresh = Fresh(Query(name, "", mesh, []), test, fresh_trials)
        for label, key in keys.items():
            chosen = np.lexsort((-quality, -key))[:top]
            outcomes[label].append(fresh(grasps.pose[chosen]))
        rows.append([name, *(f"{outcomes[n][-1].mean():.2f}" for n in names)])
    table(rows, ["object (its own grasps)", *names])
    for label, (rate, _, se_grasp, trials, count) in ((n, pooled(v)) for n, v in outcomes.items()):
        print(f"own {label:12s} {rate:.3f} +- {se_grasp:.3f} by grasp ({count} grasps, {trials} trials)")


def verified(service, queries: list[Query], test: ShakeTest, target: int, per_part: int) -> None:
    rows, totals = [], []
    for i, query in enumerate(queries):
        t_tr, s_tr, p_tr, n_tr = time_by_transfer(service, query, target, test, i, per_part)
        t_pl, s_pl, p_pl, n_pl = time_by_planning(query, target, test, i)
        rows.append(
            [query.name, f"{t_tr:.1f}", f"{s_tr:.1f}", f"{p_tr}/{n_tr}", f"{t_pl:.1f}", f"{s_pl:.1f}",
             f"{p_pl}/{n_pl}", f"{t_tr / t_pl:.2f}"]
        )  # fmt: skip
        totals.append((t_tr, s_tr, n_tr, t_pl, s_pl, n_pl, t_tr / t_pl))
    table(
        rows,
        ["query", "transfer s", "of it sim", "passed/sim", "planning s", "of it sim", "passed/sim", "ratio"],
    )
    t_tr, s_tr, n_tr, t_pl, s_pl, n_pl, _ = np.sum(totals, axis=0)
    print(
        f"time to {target} verified: transfer {t_tr:.1f} s ({s_tr:.1f} s simulating {int(n_tr)} trials), "
        f"planning {t_pl:.1f} s ({s_pl:.1f} s simulating {int(n_pl)} trials) in all; ratio transfer/planning "
        f"median {np.median([t[-1] for t in totals]):.2f}, total {t_tr / t_pl:.2f}; "
        f"{(s_tr + s_pl) / (n_tr + n_pl) * 1e3:.0f} ms per trial"
    )


if __name__ == "__main__":
    raise SystemExit(main())
