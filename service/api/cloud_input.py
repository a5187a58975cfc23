"""Point clouds and depth images in place of a mesh (API.md v3, "Point clouds and depth images").

The form fields `cloud` (a point file) or `depth` (a depth image, with `intrinsics` and optionally
`extrinsics`), and `viewpoint` and `support_plane`, become one gtp.partial call; this module is all the
routes need: `PartialField` to declare the fields, `plan_answer` to answer POST /grasps.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Annotated, Any

import numpy as np
from fastapi import Depends, File, Form, UploadFile

from gtp.gripper import Gripper
from gtp.partial import PartialView, observe, plan_partial_grasps
from gtp.pointfile import (
    CloudError,
    CloudFormatError,
    Intrinsics,
    check_transform,
    cloud_format,
    depth_format,
    depth_to_points,
    read_cloud,
    read_depth,
)
from service.api import render as views
from service.api.deps import SupportPlaneField, Svc, read_file
from service.api.jsonin import limits_of
from service.app.pose_evaluation import parse_support_plane
from service.app.usecases import Service
from service.errors import InvalidInput, UnsupportedMediaType

CloudFile = Annotated[
    UploadFile | None,
    File(
        description="instead of a mesh: a point file, .ply (vertices only), .pcd, .npy (N, 3)/(N, 6) or .xyz"
    ),
]
DepthFile = Annotated[
    UploadFile | None,
    File(description="instead of a mesh: a depth image, .png (16-bit millimetres) or .npy (float metres)"),
]
IntrinsicsField = Annotated[
    str | None, Form(max_length=1000, description='with depth: JSON {"fx", "fy", "cx", "cy"} in pixels')
]
ExtrinsicsField = Annotated[
    str | None,
    Form(max_length=2000, description="with depth: JSON 4x4 camera-to-world (rows); default identity"),
]
ViewpointField = Annotated[
    str | None,
    Form(
        max_length=500,
        description="JSON [x, y, z]: the camera position in the cloud's frame (default the origin; "
        "for a depth image, the camera's position from extrinsics)",
    ),
]


@dataclass(frozen=True)
class PartialInput:
    """A view as sent: (n, 3) points in the cloud's frame, the camera position, the plane if given."""

    points: np.ndarray
    viewpoint: np.ndarray
    support_plane: np.ndarray | None
    source: str  # "cloud" or "depth"


def _json_numbers(text: str, name: str, shape: tuple[int, ...], example: str) -> np.ndarray:
    try:
        value = np.asarray(json.loads(text), dtype=np.float64)
    except (ValueError, TypeError) as error:
        raise InvalidInput(f"'{name}' must be JSON numbers like {example}") from error
    if value.shape != shape or not np.all(np.isfinite(value)):
        raise InvalidInput(f"'{name}' must be finite numbers shaped like {example}")
    return value


def _intrinsics(text: str | None) -> Intrinsics:
    example = '{"fx": 600, "fy": 600, "cx": 319.5, "cy": 239.5}'
    if text is None:
        raise InvalidInput(f"a depth image needs 'intrinsics': JSON like {example}")
    try:
        data = json.loads(text)
        values = {key: float(data[key]) for key in ("fx", "fy", "cx", "cy")}
    except (ValueError, TypeError, KeyError) as error:
        raise InvalidInput(f"'intrinsics' must be JSON like {example}") from error
    try:
        return Intrinsics(**values)
    except CloudError as error:
        raise InvalidInput(str(error)) from error


def partial_fields(
    svc: Svc,
    cloud: CloudFile = None,
    depth: DepthFile = None,
    intrinsics: IntrinsicsField = None,
    extrinsics: ExtrinsicsField = None,
    viewpoint: ViewpointField = None,
    support_plane: SupportPlaneField = None,
) -> PartialInput | None:
    """The view in the form fields, None when the request sends neither a cloud nor a depth image."""
    if cloud is None and depth is None:
        if intrinsics is not None or extrinsics is not None:
            raise InvalidInput("'intrinsics' and 'extrinsics' go with a depth image: send the field 'depth'")
        return None
    if cloud is not None and depth is not None:
        raise InvalidInput("send either 'cloud' or 'depth', not both")
    plane = None
    if support_plane is not None:
        plane = parse_support_plane(support_plane, limits_of(svc.settings))
    try:
        if cloud is not None:
            fmt = cloud_format(cloud.filename)
            points, _ = read_cloud(read_file(svc, cloud, "cloud"), fmt)
            camera = np.zeros(3)
            source = "cloud"
        else:
            assert depth is not None
            fmt = depth_format(depth.filename)
            camera_info = _intrinsics(intrinsics)
            pose = None
            if extrinsics is not None:
                pose = check_transform(_json_numbers(extrinsics, "extrinsics", (4, 4), "[[1,0,0,0],...]"))
            image = read_depth(read_file(svc, depth, "depth"), fmt)
            points = depth_to_points(image, camera_info, pose)
            camera = np.zeros(3) if pose is None else pose[:3, 3].copy()
            source = "depth"
    except CloudFormatError as error:
        raise UnsupportedMediaType(str(error)) from error
    except CloudError as error:
        raise InvalidInput(str(error)) from error
    if viewpoint is not None:
        camera = _json_numbers(viewpoint, "viewpoint", (3,), "[0, 0, 0]")
    return PartialInput(points, camera, plane, source)


PartialField = Annotated[PartialInput | None, Depends(partial_fields)]


def observe_input(service: Service, view: PartialInput) -> PartialView:
    """The PartialView of the input, or a 422 saying what is wrong with the cloud."""
    del service
    try:
        return observe(view.points, view.viewpoint, view.support_plane)
    except CloudError as error:
        raise InvalidInput(str(error)) from error


def observed_view(seen: PartialView) -> dict[str, Any]:
    """The `observed` member of an answer: how many points came, the object's points, the plane used."""
    return {
        "points": len(seen.points),
        "object_points": np.round(seen.object_points, 6).tolist(),
        "support_plane": seen.plane.tolist(),
        "parts": len(seen.parts),
        "clusters": seen.clusters,
    }


def plan_answer(
    service: Service, view: PartialInput, n: int, *, gripper: Gripper, mu: float, rank_by: str
) -> dict[str, Any]:
    """POST /grasps for a cloud or a depth image: as for a mesh, plus `observed`."""
    seen = observe_input(service, view)
    plan = plan_partial_grasps(seen, n, gripper, mu, rng=np.random.default_rng(service.settings.seed))
    answer = views.plan_view(plan.result, False, "robust_quality" if rank_by != "quality" else "quality")
    warnings = []
    if len(plan.result.grasps) < n:
        warnings.append(
            f"{len(plan.result.grasps)} of the {n} grasps asked for were found on what the camera saw; "
            "another view of the object may give more"
        )
    if seen.clusters > 1:
        warnings.append(
            f"{seen.clusters} separate clusters stand on the support plane: grasps are for the largest; "
            "the others are kept clear of"
        )
    return {**answer, "observed": observed_view(seen), "warnings": warnings}


def segment_answer(service: Service, view: PartialInput) -> dict[str, Any]:
    """POST /segment for a cloud or a depth image: the completed parts, the part of every object point
    (in the order of observed.object_points; n_faces counts a part's points), plus `observed`."""
    seen = observe_input(service, view)
    counts = np.bincount(seen.part_labels, minlength=len(seen.parts))
    parts = [
        {"index": i, "superquadric": views.superquadric_view(sq), "n_faces": int(counts[i])}
        for i, sq in enumerate(seen.parts)
    ]
    labels = seen.part_labels.tolist()
    return {
        "parts": parts,
        "labels": labels,
        "watertight": False,
        "observed": observed_view(seen),
        "warnings": [],
    }


def neither(mesh: object, view: PartialInput | None) -> None:
    """InvalidInput unless exactly one of a mesh, a cloud or a depth image was sent."""
    if mesh is None and view is None:
        raise InvalidInput(
            "send the object: a mesh (field 'mesh'), a point cloud (field 'cloud') or a depth image "
            "(field 'depth' with 'intrinsics')"
        )
    if mesh is not None and view is not None:
        raise InvalidInput(f"send either 'mesh' or '{view.source}', not both")
