"""Simulated trials: of given poses on a given mesh (simulate_poses, behind POST /grasps/simulate and
`gtp simulate --mesh`), and of stored grasps (simulate_object: every posed grasp of an object, each result
stored as an outcome with source "simulation"). Both run gtp.simulation.simulate_grasps, in the engine
asked for or the default one (gtp.simulation.resolve_engine: the MuJoCo trial where it can run the hand,
else the PyBullet shake test).

The object's mesh is the cleaned mesh kept on its row (repositories.object_mesh), so the poses are in the
frame they were planned in. Each grasp is tried with the gripper it was stored for (its label), unless a
gripper is given. `trials` K tries each grasp K times, each trial one outcome: with execution noise
(ShakeTest.pose_noise_*) the K trials are K draws of where the hand really went, so the grasp's outcomes
measure how well it tolerates that error. Without noise the physics is deterministic and K trials would
be one trial counted K times, so K > 1 is refused then.

Determinism: trial j of a grasp draws its noise from a Generator seeded by GTP_SEED, the object id, the
grasp id and n + j, where n is the number of outcomes the grasp had before the run
(gtp.simulation.repeat_trials). The same database, seed and test give the same outcomes; a trial does not
depend on the other grasps or on K; a second run draws fresh noise instead of repeating the first.
Results are written in batches of BATCH grasps (K outcomes each), so an interrupted run keeps what it
simulated.

Cost: a trial costs tens of milliseconds of one core, plus a convex decomposition of each object once
(seconds to minutes, cached): K trials cost K times that per grasp (bench/bench_physics.py,
bench/bench_simulation.py; bench/results/figures.md records them). MuJoCo trials spread over the
machine's cores (a process pool).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh

from gtp.gripper import Gripper
from gtp.simulation import ShakeTest, SimulationUnavailable, repeat_trials, resolve_engine, simulate_grasps
from service.app.grippers import gripper_of_label, resolve_gripper
from service.app.usecases import Service
from service.errors import Conflict, InvalidInput, NotFound, SimulationNotInstalled
from service.store import repositories

SOURCE = "simulation"
BATCH = 16
# Trials one request may run (poses times trials): a few minutes of one core at most.
MAX_TRIALS = 4000
# Protocol names of the engines' trials, as the answers report them.
PROTOCOLS = {"mujoco": "acronym", "pybullet": "shake"}

# progress(done, total): grasps simulated so far of the total to simulate.
Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class SimulationSummary:
    """What simulate_object did: grasps simulated, trials run (trials_per_grasp outcomes each grasp), trials
    that held, grasps left out because they have no pose (stored before v2), and the wall time."""

    object_id: int
    simulated: int
    trials: int
    passed: int
    without_pose: int
    seconds: float

    @property
    def pass_rate(self) -> float:
        """Share of the trials that held."""
        return self.passed / self.trials if self.trials else float("nan")


def simulate_object(
    service: Service,
    object_id: int,
    *,
    gripper: Gripper | str | None = None,
    mu: float = 0.5,
    test: ShakeTest | None = None,
    trials: int = 1,
    progress: Progress | None = None,
    engine: str | None = None,
    mass: float | None = None,
) -> SimulationSummary:
    """Shake-test every stored grasp of the object that has a pose, `trials` times each; one outcome per
    trial (SOURCE).

    gripper: None tries each grasp with the gripper it was stored for; else a Gripper, preset name or JSON
    text for all. engine: "mujoco", "pybullet" or None for the default of each gripper; mass: the object's
    mass in kg (None: from its volume at the test's density). ValueError when trials < 1, or > 1 with a
    noiseless test. NotFound when there is no such
    object; Conflict when it was stored before its mesh was kept. Raises
    gtp.simulation.SimulationUnavailable when pybullet is not installed.
    """
    start = time.perf_counter()
    test = test or ShakeTest()
    check_trials(trials, test)
    mesh, ids, poses, labels = _posed_grasps(service, object_id)
    hand = None if gripper is None else resolve_gripper(gripper)
    posed = np.flatnonzero(np.isfinite(poses).all(axis=(1, 2)))
    with service.db.read() as session:
        before = repositories.outcome_counts(session, ids[posed].tolist())
    seed = (service.settings.seed, object_id)
    done = passed = 0
    for label in sorted({labels[i] or "" for i in posed}):
        group = [i for i in posed if (labels[i] or "") == label]
        hand_of_group = hand or gripper_of_label(label or None) or resolve_gripper(None)
        ran = resolve_engine(engine, hand_of_group)
        note = f"gtp {ran} trial ({PROTOCOLS[ran]}), mu {mu:g}"
        for chunk in (group[s : s + BATCH] for s in range(0, len(group), BATCH)):
            keys = ids[chunk].tolist()
            first = [before.get(k, (0, 0))[0] for k in keys]
            repeated, rngs = repeat_trials(poses[chunk], keys, trials, seed, first)
            result = simulate_grasps(
                mesh, repeated, hand_of_group, mu, rng=rngs, test=test, engine=ran, mass=mass, workers=None
            )
            with service.db.write() as session:
                repositories.add_outcomes(
                    session, np.repeat(keys, trials).tolist(), result.passed.tolist(), SOURCE, note
                )
            done += len(chunk)
            passed += int(result.passed.sum())
            if progress is not None:
                progress(done, len(posed))
    seconds = time.perf_counter() - start
    return SimulationSummary(object_id, done, done * trials, passed, len(ids) - len(posed), seconds)


def check_trials(trials: int, test: ShakeTest) -> None:
    """ValueError unless trials >= 1, and 1 when the test has no execution noise (module docstring)."""
    if trials < 1:
        raise ValueError(f"trials per grasp must be >= 1, got {trials}")
    if trials > 1 and test.pose_noise_m == 0 and test.pose_noise_deg == 0:
        raise ValueError(
            f"{trials} trials per grasp without pose noise would repeat one deterministic trial {trials} "
            "times; give pose noise (pose_noise_m / pose_noise_deg) or 1 trial"
        )


def _posed_grasps(
    service: Service, object_id: int
) -> tuple[trimesh.Trimesh, np.ndarray, np.ndarray, list[str | None]]:
    """The object's stored mesh, (k,) grasp ids, (k, 4, 4) poses (NaN where none) and gripper labels."""
    with service.db.read() as session:
        if repositories.get_object(session, object_id) is None:
            raise NotFound(f"there is no object {object_id}; GET /objects lists the stored ones")
        stored_mesh = repositories.object_mesh(session, object_id)
        grasps = repositories.object_grasps(session, object_id)
    if stored_mesh is None:
        raise Conflict(
            f"object {object_id} was stored before gtp kept meshes (migration 0003); store it again to "
            "simulate its grasps"
        )
    mesh = trimesh.Trimesh(*stored_mesh, process=False)
    return mesh, grasps.ids, grasps.pose, grasps.grippers


def simulate_poses(
    mesh: trimesh.Trimesh,
    poses: np.ndarray,
    *,
    seed: int,
    gripper: Gripper,
    mu: float,
    mass: float | None = None,
    trials: int = 1,
    pose_noise_mm: float = 0.0,
    pose_noise_deg: float = 0.0,
    engine: str | None = None,
) -> dict:
    """Physics trials of (k, 4, 4) mesh_from_gripper poses on the mesh: the answer of POST /grasps/simulate.

    {"results": one per pose in order, {"success", "closed", "start_collision", "slip_m", "turn_deg"} (with
    trials > 1 also "successes" and "trials"; success then means most trials held, closed and
    start_collision most trials, slip_m and turn_deg the median over the trials that closed), "stats":
    {"engine", "protocol", "ms_per_trial", "trials", "hulls", "seconds"}}. Trial j of pose i draws its
    noise from (seed, i, j). InvalidInput for a pose that is not rigid, bad trial counts or too many trials;
    SimulationNotInstalled when the engine is not installed.
    """
    if not (pose_noise_mm >= 0 and pose_noise_deg >= 0):
        raise InvalidInput("pose_noise_mm and pose_noise_deg must be >= 0")
    test = ShakeTest(pose_noise_m=pose_noise_mm / 1000, pose_noise_deg=pose_noise_deg)
    try:
        check_trials(trials, test)
        ran = resolve_engine(engine, gripper)
    except ValueError as error:
        raise InvalidInput(str(error)) from error
    if len(poses) * trials > MAX_TRIALS:
        raise InvalidInput(
            f"{len(poses)} poses x {trials} trials is over the limit of {MAX_TRIALS} trials per request; "
            "send fewer poses or trials per request"
        )
    rotations = poses[:, :3, :3]
    rigid = np.abs(rotations @ np.transpose(rotations, (0, 2, 1)) - np.eye(3)).max(axis=(1, 2)) < 1e-4
    rigid &= np.abs(np.linalg.det(rotations) - 1) < 1e-4
    rigid &= np.allclose(poses[:, 3], [0.0, 0.0, 0.0, 1.0], atol=1e-6, rtol=0)
    if not rigid.all():
        bad = int(np.flatnonzero(~rigid)[0])
        raise InvalidInput(
            f"pose {bad} is not a rigid transform: its 3x3 block must be a rotation and its last row 0 0 0 1"
        )
    repeated, rngs = repeat_trials(poses, list(range(len(poses))), trials, (seed,))
    start = time.perf_counter()
    try:
        result = simulate_grasps(
            mesh, repeated, gripper, mu, rng=rngs, test=test, engine=ran, mass=mass, workers=None
        )
    except SimulationUnavailable as error:
        raise SimulationNotInstalled(str(error)) from error
    seconds = time.perf_counter() - start
    results = []
    for i in range(len(poses)):
        part = slice(i * trials, (i + 1) * trials)
        passed, closed = result.passed[part], result.closed[part]
        slip, turn = result.slip[part][closed], result.turn_deg[part][closed]
        entry: dict = {
            "success": bool(2 * passed.sum() > trials),
            "closed": bool(2 * closed.sum() > trials),
            "start_collision": bool(2 * result.start_collision[part].sum() > trials),
            "slip_m": float(np.median(slip)) if len(slip) else None,
            "turn_deg": float(np.median(turn)) if len(turn) else None,
        }
        if trials > 1:
            entry["successes"] = int(passed.sum())
            entry["trials"] = trials
        results.append(entry)
    stats = {
        "engine": ran,
        "protocol": PROTOCOLS[ran],
        "ms_per_trial": float(result.seconds.mean() * 1e3) if len(result) else 0.0,
        "trials": len(result),
        "hulls": int(result.hulls),
        "seconds": seconds,
    }
    return {"results": results, "stats": stats}
