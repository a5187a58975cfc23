"""The pose-evaluation use-case: score gripper poses a client sends (another planner's, a dataset's)."""

from __future__ import annotations

from typing import Any

import numpy as np
import trimesh

from gtp.gripper import Gripper
from gtp.jsonlimits import JsonLimits
from gtp.robot_grasps import PoseError, PoseEvaluation, evaluate_poses
from service.api.jsonin import parse_json
from service.app.usecases import Service
from service.errors import InvalidInput, PayloadTooLarge

# Poses one request may score; 10,000 take about 10 s on 2 cores on a 16k-face mesh.
MAX_POSES = 10_000


# Room per pose in the JSON text: 16 numbers of up to 24 characters with brackets, commas and indentation.
BYTES_PER_POSE = 600


def parse_poses(text: str | bytes, limits: JsonLimits | None = None) -> np.ndarray:
    """(k, 4, 4) float poses of JSON text holding an array of 4x4 matrices; InvalidInput names the index.

    A text longer than MAX_POSES poses can be is refused (413) before it is parsed."""
    most = MAX_POSES * BYTES_PER_POSE
    if len(text) > most:
        raise PayloadTooLarge(
            f"field 'poses' is {len(text)} bytes, more than {MAX_POSES} poses (the limit) can take "
            f"({most} bytes); send them in batches"
        )
    hint = "send an array of 4x4 gripper poses (rows) in the mesh frame"
    data: Any = parse_json(text, "poses", limits, hint)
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
