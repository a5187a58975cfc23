"""Robot-ready grasps: GET /grippers, POST /grasps/evaluate, POST /grasps/simulate, GET
/objects/{id}/grasps (export)."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Depends, File, Form, Query, Response, UploadFile
from fastapi.responses import JSONResponse

from gtp.defaults import DEFAULT_MU
from gtp.gripper import DEFAULT_GRIPPER, PRESETS
from gtp.hand import approach_width
from service.api import render as views
from service.api.bodies import CheckedRoute
from service.api.deps import (
    HEAVY,
    FormatField,
    GripperField,
    MeshField,
    MuField,
    ObjectId,
    SupportPlaneField,
    Svc,
    WidthField,
    load_upload,
    read_file,
    require_key,
)
from service.api.jsonin import limits_of
from service.api.openapi import WRITE_SECURITY
from service.api.schemas import (
    EvaluateOut,
    ExportOut,
    GripperOut,
    GrippersOut,
    SimulateOut,
    problem_responses,
)
from service.app import export
from service.app.grippers import gripper_detail, resolve_gripper
from service.app.pose_evaluation import BYTES_PER_POSE, MAX_POSES, evaluate, parse_poses, parse_support_plane
from service.app.simulate import simulate_poses
from service.errors import Conflict, InvalidInput, NotFound

router = APIRouter(route_class=CheckedRoute, tags=["robot"])

ArchiveField = Annotated[UploadFile, File(description="a zip holding the hand's URDF and its meshes")]
SpecField = Annotated[
    UploadFile | str,
    File(description="JSON: name, base_link, finger_joint, pad_links, open, closed, max_force? (API.md v3)"),
]
PosesField = Annotated[
    UploadFile | str | None,
    File(description="a JSON array of 4x4 gripper poses (rows) in the mesh frame: a form field or a file"),
]


@router.get("/grippers", response_model=GrippersOut, summary="The gripper presets and stored hands")
def get_grippers(svc: Svc) -> dict:
    """The presets and the hands stored with POST /grippers, with their geometry and kinematics
    (gripper frame: origin at the mounting face, z approach, x closing)."""
    stored = [g for name in svc.hands.names() if (g := svc.hands.gripper(name)) is not None]
    return {
        "default": DEFAULT_GRIPPER,
        "grippers": [gripper_detail(g) for g in [*(g for _, g in sorted(PRESETS.items())), *stored]],
    }


@router.get(
    "/grippers/{name}",
    response_model=GripperOut,
    summary="One gripper: a preset or a stored hand",
    responses=problem_responses(404),
)
def get_gripper_named(svc: Svc, name: str) -> dict:
    """The preset or stored hand of that name, as GET /grippers shows it."""
    gripper = PRESETS.get(name) or svc.hands.gripper(name)
    if gripper is None:
        raise NotFound(f"no gripper is named {name!r}; GET /grippers lists them")
    return gripper_detail(gripper)


@router.post(
    "/grippers",
    response_model=GripperOut,
    status_code=201,
    summary="Store a hand from its URDF",
    responses=problem_responses(401, 409, 413, 422),
    dependencies=[Depends(require_key)],
    openapi_extra=WRITE_SECURITY,
)
def post_gripper(svc: Svc, archive: ArchiveField, spec: SpecField) -> dict:
    """A user's hand: a zip of its URDF and meshes (`archive`) and the JSON naming its parts (`spec`:
    name, base_link, finger_joint, pad_links [left, right], open, closed, max_force?); usable as
    `gripper=<name>` everywhere once stored."""
    data = read_file(svc, archive, "hand archive")
    text = (
        spec if isinstance(spec, str) else read_file(svc, spec, "hand description").decode("utf-8", "replace")
    )
    return gripper_detail(svc.hands.add(data, text, limits_of(svc.settings)))


@router.delete(
    "/grippers/{name}",
    status_code=204,
    summary="Delete a stored hand",
    responses=problem_responses(401, 404, 409),
    dependencies=[Depends(require_key)],
    openapi_extra=WRITE_SECURITY,
)
def delete_gripper(svc: Svc, name: str) -> Response:
    """Remove a stored hand (409 while stored grasps were planned for it; presets cannot be deleted)."""
    if name in PRESETS:
        raise Conflict(f"{name!r} is a preset; only hands stored with POST /grippers can be deleted")
    svc.hands.delete(name)
    return Response(status_code=204)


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
    support_plane: SupportPlaneField = None,
) -> dict:
    """Score given gripper poses on the mesh: contacts where the jaws close, collision, qualities, valid."""
    hand = resolve_gripper(gripper, gripper_width)
    if poses is None:
        raise InvalidInput("field 'poses' is missing: send a JSON array of 4x4 gripper poses")
    # A file is read no further than the longest text the poses' limit allows (refused past it).
    text = poses if isinstance(poses, str) else poses.file.read(MAX_POSES * BYTES_PER_POSE + 1)
    given = parse_poses(text, limits_of(svc.settings))
    plane = parse_support_plane(support_plane, limits_of(svc.settings))
    _, loaded = load_upload(svc, mesh, file_format)
    evaluation = evaluate(svc, loaded.mesh, given, gripper=hand, mu=mu, plane=plane)
    return views.with_opening(views.evaluation_view(evaluation, loaded.watertight), approach_width(hand))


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
