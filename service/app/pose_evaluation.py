"""The pose-evaluation use-case: score gripper poses a client sends (another planner's, a dataset's)."""

from __future__ import annotations

from typing import Any

import numpy as np
import trimesh

from gtp.gripper import Gripper
from gtp.jsonlimits import JsonLimits
from gtp.poses import CollisionChecker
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


def parse_support_plane(text: str | None, limits: JsonLimits | None = None) -> np.ndarray | None:
    """(4,) the plane [a, b, c, d] of a `support_plane` field with (a, b, c) of unit length; None when the
    field is absent; InvalidInput for anything but four finite numbers with a non-zero normal."""
    if text is None or not text.strip():
        return None
    hint = "send [a, b, c, d] with a*x + b*y + c*z + d = 0 and (a, b, c) towards the object"
    data: Any = parse_json(text, "support_plane", limits, hint)
    if (
        not isinstance(data, list)
        or len(data) != 4
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in data)
    ):
        raise InvalidInput(f"support_plane must be a JSON array of 4 numbers; {hint}")
    plane = np.asarray(data, dtype=np.float64)
    norm = float(np.linalg.norm(plane[:3]))
    if not np.isfinite(plane).all() or norm < 1e-9:
        raise InvalidInput(f"support_plane needs finite numbers and a non-zero normal (a, b, c); {hint}")
    return plane / norm


def _is_matrix(pose: Any) -> bool:
    return (
        isinstance(pose, list)
        and len(pose) == 4
        and all(isinstance(r, list) and len(r) == 4 for r in pose)
        and all(isinstance(v, int | float) and not isinstance(v, bool) for r in pose for v in r)
    )


def evaluate(
    service: Service,
    mesh: trimesh.Trimesh,
    poses: np.ndarray,
    *,
    gripper: Gripper,
    mu: float,
    plane: np.ndarray | None = None,
) -> PoseEvaluation:
    """PoseEvaluation of the poses on the mesh (hands kept above the support plane, when given), seeded by
    the service's seed; a bad pose is a 422."""
    checker = CollisionChecker(mesh, plane)
    rng = np.random.default_rng(service.settings.seed)
    try:
        return evaluate_poses(mesh, poses, gripper, mu, rng=rng, checker=checker)
    except PoseError as error:
        raise InvalidInput(str(error)) from error
