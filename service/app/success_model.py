"""The success model the database's trials teach (gtp.knowledge.SuccessModel), as transfer's prior.

A stored grasp's trials say how it fared on its own object; carried to another object they say little
(bench/README.md, bench_knowledge). What does carry is how success depends on a grasp's pose about its
object: where the centre of mass sits from the grasp centre along the gripper's axes, the object's mass,
the width over the opening, robust quality and quality (gtp.knowledge.shake_features). A logistic model
of every tried stored grasp's outcomes on those features, evaluated for each grasp posed on the query,
is the prior mean of its predicted success in place of its robust quality (GTP_PRIOR=learned).

The model is fitted from the grasps with outcomes of every stored object a transfer does not exclude,
once there are MIN_TRIED_GRASPS of them on MIN_OBJECTS objects or more (robust quality is the prior
until then), and kept in memory: fitted again when an outcome or object is added, and at least every
REFIT_S seconds (deletes). Each object's centre of mass and mass are computed from its kept mesh once
per process (gtp.simulation.mass_properties: its hull when the mesh is not watertight).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import trimesh
from sqlalchemy.orm import Session

from gtp.grasps import Grasps
from gtp.gripper import Gripper
from gtp.knowledge import SuccessModel, shake_features
from gtp.simulation import mass_properties
from service.store import repositories

MIN_TRIED_GRASPS = 50
MIN_OBJECTS = 2
REFIT_S = 60.0


@dataclass(frozen=True)
class _Fitted:
    version: tuple[int, int]
    at: float
    model: SuccessModel | None


class ModelCache:
    """Fitted success models by the set of excluded objects, and the objects' mass properties."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._fitted: dict[frozenset[int], _Fitted] = {}
        self._bodies: dict[int, tuple[np.ndarray, float]] = {}

    def model(self, session: Session, excluded: Iterable[int] = ()) -> SuccessModel | None:
        """The model of the stored trials of every object not excluded; None while there are too few."""
        key = frozenset(int(i) for i in excluded)
        version = repositories.knowledge_version(session)
        with self._lock:
            fitted = self._fitted.get(key)
            if fitted is not None and fitted.version == version and time.monotonic() - fitted.at < REFIT_S:
                return fitted.model
        model = self._fit(session, key)
        with self._lock:
            self._fitted[key] = _Fitted(version, time.monotonic(), model)
        return model

    def _fit(self, session: Session, excluded: frozenset[int]) -> SuccessModel | None:
        rows = [
            (t, body)
            for t in repositories.tried_grasps(session)
            if t.object_id not in excluded and (body := self._body(session, t.object_id)) is not None
        ]
        tried = sum(len(t.ids) for t, _ in rows)
        if tried < MIN_TRIED_GRASPS or len({t.object_id for t, _ in rows}) < MIN_OBJECTS:
            return None
        features = [
            shake_features(
                t.pose, t.gripper.centre_depth, t.gripper.max_opening, t.robust_quality,
                t.grasps.quality, t.grasps.width, *body,
            )
            for t, body in rows
        ]  # fmt: skip
        trials = np.concatenate([t.trials for t, _ in rows])
        successes = np.concatenate([t.successes for t, _ in rows])
        return SuccessModel.fit(np.concatenate(features), trials, successes)

    def _body(self, session: Session, object_id: int) -> tuple[np.ndarray, float] | None:
        """The object's centre of mass and mass; None when it was stored before its mesh was kept."""
        if object_id not in self._bodies:
            kept = repositories.object_mesh(session, object_id)
            if kept is None:
                return None
            self._bodies[object_id] = mass_properties(trimesh.Trimesh(*kept, process=False))
        return self._bodies[object_id]


class PosedGrasps(Protocol):
    """Grasps posed on a query (gtp.outcome.TransferredGrasps, gtp.robot_grasps.RobotGrasps)."""

    @property
    def grasps(self) -> Grasps: ...
    @property
    def pose(self) -> np.ndarray: ...
    @property
    def robust_quality(self) -> np.ndarray: ...


def query_prior(
    model: SuccessModel, body: tuple[np.ndarray, float], gripper: Gripper
) -> Callable[[PosedGrasps], np.ndarray]:
    """A transfer prior (gtp.pipeline.TransferRequest.prior): the model's success probability of each
    grasp as posed on the query, whose centre of mass and mass are `body` (gtp.simulation.mass_properties)."""
    com, mass = body

    def prior(found: PosedGrasps) -> np.ndarray:
        return model.predict(
            shake_features(
                found.pose, gripper.centre_depth, gripper.max_opening, found.robust_quality,
                found.grasps.quality, found.grasps.width, com, mass,
            )
        )  # fmt: skip

    return prior
