"""Simulated trials of stored grasps: the PyBullet shake test (gtp.simulation) on every posed grasp of an
object, each result stored as an outcome with source "simulation".

The object's mesh is the cleaned mesh kept on its row (repositories.object_mesh), so the poses are in the
frame they were planned in. Each grasp is tried with the gripper it was stored for (its label), unless a
gripper is given. The execution noise (ShakeTest.pose_noise_*) is drawn from a Generator seeded by
GTP_SEED and the object id: the same database, seed and test give the same outcomes. Results are written
in batches of BATCH grasps, so an interrupted run keeps what it simulated.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh

from gtp.gripper import Gripper
from gtp.simulation import ShakeTest, simulate_grasps
from service.errors import Conflict, NotFound
from service.grippers import gripper_of_label, resolve_gripper
from service.store import repositories
from service.usecases import Service

SOURCE = "simulation"
BATCH = 16

# progress(done, total): grasps simulated so far of the total to simulate.
Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class SimulationSummary:
    """What simulate_object did: grasps simulated (one outcome each), how many held, grasps left out
    because they have no pose (stored before v2), and the wall time."""

    object_id: int
    simulated: int
    passed: int
    without_pose: int
    seconds: float

    @property
    def pass_rate(self) -> float:
        return self.passed / self.simulated if self.simulated else float("nan")


def simulate_object(
    service: Service,
    object_id: int,
    *,
    gripper: Gripper | str | None = None,
    mu: float = 0.5,
    test: ShakeTest | None = None,
    progress: Progress | None = None,
) -> SimulationSummary:
    """Shake-test every stored grasp of the object that has a pose; one outcome per grasp (SOURCE).

    gripper: None tries each grasp with the gripper it was stored for; else a Gripper, preset name or JSON
    text for all. NotFound when there is no such object; Conflict when it was stored before its mesh was
    kept. Raises gtp.simulation.SimulationUnavailable when pybullet is not installed.
    """
    start = time.perf_counter()
    mesh, ids, poses, labels = _posed_grasps(service, object_id)
    hand = None if gripper is None else resolve_gripper(gripper)
    rng = np.random.default_rng([service.settings.seed, object_id])
    test = test or ShakeTest()
    posed = np.flatnonzero(np.isfinite(poses).all(axis=(1, 2)))
    note = f"gtp shake test, mu {mu:g}"
    done = passed = 0
    for label in sorted({labels[i] or "" for i in posed}):
        group = [i for i in posed if (labels[i] or "") == label]
        hand_of_group = hand or gripper_of_label(label or None) or resolve_gripper(None)
        for chunk in (group[s : s + BATCH] for s in range(0, len(group), BATCH)):
            result = simulate_grasps(mesh, poses[chunk], hand_of_group, mu, rng=rng, test=test)
            with service.db.write() as session:
                repositories.add_outcomes(session, ids[chunk].tolist(), result.passed.tolist(), SOURCE, note)
            done += len(chunk)
            passed += int(result.passed.sum())
            if progress is not None:
                progress(done, len(posed))
    return SimulationSummary(object_id, done, passed, len(ids) - len(posed), time.perf_counter() - start)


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
