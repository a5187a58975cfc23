"""Robot-ready grasps: GET /grippers, POST /grasps/evaluate, POST /grasps/simulate, GET
/objects/{id}/grasps (export)."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, File, Form, Query, Response, UploadFile
from fastapi.responses import JSONResponse

from gtp.defaults import DEFAULT_MU
from gtp.gripper import DEFAULT_GRIPPER, PRESETS
from service.api import render as views
from service.api.bodies import CheckedRoute
from service.api.deps import (
    HEAVY,
    FormatField,
    GripperField,
    MeshField,
    MuField,
    ObjectId,
    Svc,
    WidthField,
    load_upload,
)
from service.api.jsonin import limits_of
from service.api.schemas import EvaluateOut, ExportOut, GrippersOut, SimulateOut, problem_responses
from service.app import export
from service.app.grippers import resolve_gripper
from service.app.pose_evaluation import BYTES_PER_POSE, MAX_POSES, evaluate, parse_poses
from service.app.simulate import simulate_poses
from service.errors import InvalidInput

router = APIRouter(route_class=CheckedRoute, tags=["robot"])

PosesField = Annotated[
    UploadFile | str | None,
    File(description="a JSON array of 4x4 gripper poses (rows) in the mesh frame: a form field or a file"),
]


@router.get("/grippers", response_model=GrippersOut, summary="The gripper presets")
def get_grippers() -> dict:
    """The gripper presets with their geometry (gripper frame: z approach, x closing)."""
    return {
        "default": DEFAULT_GRIPPER,
        "grippers": [views.gripper_detail_view(g) for _, g in sorted(PRESETS.items())],
    }


@router.post(
    "/grasps/evaluate",
    response_model=EvaluateOut,
    summary="Score given gripper poses on a mesh",
    responses=problem_responses(413, 415, 422, 503),
    dependencies=[HEAVY],
)
def post_evaluate(
    svc: Svc,
    mesh: MeshField,
    poses: PosesField = None,
    gripper: GripperField = None,
    gripper_width: WidthField = None,
    mu: MuField = DEFAULT_MU,
    file_format: FormatField = None,
) -> dict:
    """Score given gripper poses on the mesh: contacts where the jaws close, collision, qualities, valid."""
    hand = resolve_gripper(gripper, gripper_width)
    if poses is None:
        raise InvalidInput("field 'poses' is missing: send a JSON array of 4x4 gripper poses")
    # A file is read no further than the longest text the poses' limit allows (refused past it).
    text = poses if isinstance(poses, str) else poses.file.read(MAX_POSES * BYTES_PER_POSE + 1)
    given = parse_poses(text, limits_of(svc.settings))
    _, loaded = load_upload(svc, mesh, file_format)
    evaluation = evaluate(svc, loaded.mesh, given, gripper=hand, mu=mu)
    return views.evaluation_view(evaluation, loaded.watertight)


ExportFormat = Literal["json", "acronym", "graspnet", "moveit"]
_FORMATS = (
    "json (v2), acronym (ACRONYM HDF5), graspnet (graspnetAPI GraspGroup .npy, float32 (N, 17)) or "
    "moveit (a JSON list of moveit_msgs/Grasp)"
)
_SKIPPED = {
    "X-Skipped-Without-Pose": {
        "description": "graspnet, moveit: stored grasps left out for want of a pose (stored before v2)",
        "schema": {"type": "integer"},
    }
}


@router.post(
    "/grasps/simulate",
    response_model=SimulateOut,
    response_model_exclude_unset=True,
    summary="Physics trials of given gripper poses on a mesh",
    responses=problem_responses(413, 415, 422, 503),
    dependencies=[HEAVY],
)
def post_simulate(
    svc: Svc,
    mesh: MeshField,
    poses: PosesField = None,
    gripper: GripperField = None,
    mass: Annotated[
        float | None, Form(gt=0, le=1000.0, description="object mass, kg; default: its volume at 1000 kg/m^3")
    ] = None,
    friction: Annotated[
        float | None, Form(gt=0, le=10.0, description="object friction coefficient; default: mu")
    ] = None,
    mu: MuField = DEFAULT_MU,
    trials: Annotated[int, Form(ge=1, le=100, description="trials per pose; more than 1 needs noise")] = 1,
    pose_noise_mm: Annotated[
        float, Form(ge=0, le=100.0, description="std of each trial's execution noise, millimetres")
    ] = 0.0,
    pose_noise_deg: Annotated[
        float, Form(ge=0, le=90.0, description="std of each trial's execution noise, degrees")
    ] = 0.0,
    engine: Annotated[
        Literal["mujoco", "pybullet"] | None,
        Form(description="physics engine; default mujoco where it has a model of the hand, else pybullet"),
    ] = None,
    file_format: FormatField = None,
) -> dict:
    """Close, lift and shake the gripper at each pose on the mesh: did the object stay in the hand."""
    hand = resolve_gripper(gripper)
    if poses is None:
        raise InvalidInput("field 'poses' is missing: send a JSON array of 4x4 gripper poses")
    given = parse_poses(poses if isinstance(poses, str) else poses.file.read())
    _, loaded = load_upload(svc, mesh, file_format)
    return simulate_poses(
        loaded.mesh, given, seed=svc.settings.seed, gripper=hand, mu=friction if friction is not None else mu,
        mass=mass, trials=trials, pose_noise_mm=pose_noise_mm, pose_noise_deg=pose_noise_deg,
        engine=engine or svc.settings.simulate_engine,
    )  # fmt: skip


@router.get(
    "/objects/{object_id}/grasps",
    response_model=ExportOut,
    summary="Export a stored object's grasps",
    responses={
        200: {
            "content": {"application/x-hdf5": {}, "application/octet-stream": {}},
            "description": "JSON (json: the object and its grasps; moveit: a list of moveit_msgs/Grasp), "
            "HDF5 (acronym) or a .npy array (graspnet)",
            "headers": _SKIPPED,
        },
        **problem_responses(404, 422, 503),
    },
)
def get_object_grasps(
    svc: Svc,
    object_id: ObjectId,
    format: Annotated[ExportFormat, Query(description=_FORMATS)] = "json",
    gripper: Annotated[
        str | None, Query(description="only the grasps planned for this gripper: a preset name or its JSON")
    ] = None,
    frame_id: Annotated[
        str | None,
        Query(max_length=200, description="moveit: the frame of the poses (default object_<id>)"),
    ] = None,
    joint_prefix: Annotated[
        str,
        Query(max_length=100, description="moveit: the robot description's joint prefix, e.g. panda_"),
    ] = "",
) -> Response | dict:
    """Every stored grasp of the object: v2 JSON, ACRONYM HDF5, graspnetAPI .npy or MoveIt Grasp JSON."""
    gripper = (gripper or "").strip() or None
    if format == "json":
        return export.export_json(svc, object_id, gripper)
    if format == "moveit":
        grasps, skipped = export.export_moveit(svc, object_id, gripper, frame_id or None, joint_prefix)
        return JSONResponse(grasps, headers={"X-Skipped-Without-Pose": str(skipped)})
    if format == "graspnet":
        data, skipped = export.export_graspnet(svc, object_id, gripper)
        return Response(
            data,
            media_type="application/octet-stream",
            headers={
                "Content-Disposition": f'attachment; filename="object-{object_id}.npy"',
                "X-Skipped-Without-Pose": str(skipped),
            },
        )
    return Response(
        export.export_acronym(svc, object_id, gripper),
        media_type="application/x-hdf5",
        headers={"Content-Disposition": f'attachment; filename="object-{object_id}.h5"'},
    )
