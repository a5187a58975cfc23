"""The pose-evaluation use-case: score gripper poses a client sends (another planner's, a dataset's)."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import trimesh

from gtp.gripper import Gripper
from gtp.robot_grasps import PoseError, PoseEvaluation, evaluate_poses
from service.errors import InvalidInput
from service.usecases import Service

# Poses one request may score; 10,000 take about 10 s on 2 cores on a 16k-face mesh.
MAX_POSES = 10_000


def parse_poses(text: str | bytes) -> np.ndarray:
    """(k, 4, 4) float poses of JSON text holding an array of 4x4 matrices; InvalidInput names the index."""
    try:
        data: Any = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise InvalidInput(
            f"poses is not valid JSON ({error}); send an array of 4x4 gripper poses (rows) in the mesh frame"
        ) from error
    if not isinstance(data, list) or not data:
        raise InvalidInput("poses must be a non-empty JSON array of 4x4 gripper poses (rows)")
    if len(data) > MAX_POSES:
        raise InvalidInput(f"{len(data)} poses is over the limit of {MAX_POSES}; send them in batches")
    for i, pose in enumerate(data):
        if not _is_matrix(pose):
            raise InvalidInput(f"pose {i} is not a 4x4 array of numbers: each pose is 4 rows of 4 numbers")
    return np.asarray(data, dtype=np.float64)


def _is_matrix(pose: Any) -> bool:
    return (
        isinstance(pose, list)
        and len(pose) == 4
        and all(isinstance(r, list) and len(r) == 4 for r in pose)
        and all(isinstance(v, int | float) and not isinstance(v, bool) for r in pose for v in r)
    )


def evaluate(
    service: Service, mesh: trimesh.Trimesh, poses: np.ndarray, *, gripper: Gripper, mu: float
) -> PoseEvaluation:
    """PoseEvaluation of the poses on the mesh, seeded by the service's seed; a bad pose is a 422."""
    try:
        return evaluate_poses(mesh, poses, gripper, mu, rng=np.random.default_rng(service.settings.seed))
    except PoseError as error:
        raise InvalidInput(str(error)) from error
