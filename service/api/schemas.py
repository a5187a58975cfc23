"""JSON shapes of the HTTP contract (docs/api.md), used for responses and the /docs page."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Pair = Annotated[list[Vec3], Field(min_length=2, max_length=2)]
Rows3 = Annotated[list[Vec3], Field(min_length=3, max_length=3)]

MeshFormat = Literal["stl", "obj", "ply", "off", "glb"]
TransferMethod = Literal["gtp", "paper"]
GraspOrigin = Literal["transferred", "adapted", "planned"]

QUALITY = (
    "antipodality in [0, 1]: with u = (c2 - c1)/|c2 - c1|, 1 - max(angle(u, -n1), angle(u, n2)) / atan(mu), "
    "clipped at 0. Above 0 exactly when both jaws' pushes lie inside their friction cones; 1 is perfectly "
    "antipodal"
)
DISTANCE = (
    "how unlike the query part the stored part is; 0 for the same normalised solid, smaller is more alike. "
    "The scale depends on `method`: for 'paper' it is the study's volume difference of the two "
    "normalised superquadrics, in [0, 1]; for 'gtp' it is gtp's combined distance (that volume difference "
    "plus size, proportion and surface-shape terms), which can exceed 1. Compare distances only within one "
    "method"
)
SQ_EXAMPLE = {
    "shape": [0.1, 1.0],
    "scale": [0.02, 0.02, 0.06],
    "euler": [0.0, 0.0, 0.0],
    "rotation": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    "translation": [0.0, 0.0, 0.05],
}
GRASP_EXAMPLE = {
    "contacts": [[-0.02, 0.0, 0.05], [0.02, 0.0, 0.05]],
    "normals": [[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]],
    "width": 0.04,
    "quality": 0.97,
}


def _examples(*examples: dict[str, Any]) -> ConfigDict:
    return ConfigDict(json_schema_extra={"examples": list(examples)})


class SuperquadricOut(BaseModel):
    model_config = _examples(SQ_EXAMPLE)

    shape: Annotated[list[float], Field(min_length=2, max_length=2)] = Field(
        description="[e1, e2]: e1 the north-south (z) exponent, e2 the east-west (x-y) one; 1 is round, "
        "near 0 square"
    )
    scale: Vec3 = Field(description="[a1, a2, a3]: half-extents along the part's own x, y, z, metres")
    euler: Vec3 = Field(description="extrinsic xyz Euler angles of `rotation`, radians in [0, 2 pi)")
    rotation: Rows3 = Field(description="3x3 rotation by rows, part frame to mesh frame")
    translation: Vec3 = Field(description="the part's centre in the mesh frame, metres")


Pose = list[list[float]]


class GraspOut(BaseModel):
    model_config = _examples(GRASP_EXAMPLE)

    contacts: Pair = Field(description="the two jaw contacts [[x, y, z], [x, y, z]] on the mesh's surface, m")
    normals: Pair = Field(description="outward unit normals of the faces the two contacts lie on")
    width: float = Field(description="|c2 - c1|: the distance between the contacts where the pads stop, m")
    quality: float = Field(ge=0, le=1, description=QUALITY)
    pose: Pose | None = Field(
        None,
        description="v2: the gripper frame in the mesh frame, 4x4 by rows (z approach, x closing through "
        "both contacts, grasp centre at their midpoint); the opened gripper there misses the object",
    )
    approach: Vec3 | None = Field(None, description="v2: the approach direction, the pose's z axis")
    robust_quality: float | None = Field(
        None, description="v2: probability of force closure under pose and friction noise, in [0, 1]"
    )
    collision_free: bool | None = Field(
        None,
        description="v3: every link but the pads clears the object (and the support plane) all along the "
        "closing sweep from `opening` to the grasp, and the pads clear it until they touch",
    )
    opening: float | None = Field(
        None, description="v3: the pre-grasp pad separation the pose was checked with, m"
    )


GripperLabel = str | dict[str, Any] | None


class StoredGraspOut(GraspOut):
    model_config = _examples({**GRASP_EXAMPLE, "id": 117})

    id: int
    clearance: float | None = Field(
        None, description="v2: lower bound on the opened gripper's distance to the object, metres"
    )
    gripper: GripperLabel = Field(
        None, description="v2: the gripper the grasp was planned for: a preset name or its JSON object"
    )
    tags: list[str] = Field(default_factory=list, description="v2: user tags of the grasp")


class ObjectOut(BaseModel):
    model_config = _examples(
        {
            "id": 3,
            "name": "mug",
            "category": "mug",
            "sha256": "9f2c...",
            "n_faces": 5120,
            "format": "ply",
            "watertight": True,
            "created_at": "2026-01-01T12:00:00Z",
        }
    )

    id: int
    name: str = Field(description="the name given at upload (POST /parts field `name`)")
    category: str | None
    sha256: str = Field(description="sha256 of the uploaded bytes: the same bytes are stored once")
    n_faces: int
    format: MeshFormat
    watertight: bool
    created_at: datetime | None = Field(None, description="when it was stored, UTC")

    @field_validator("created_at")
    @classmethod
    def _in_utc(cls, value: datetime | None) -> datetime | None:
        # SQLite hands back the UTC CURRENT_TIMESTAMP without a zone; Postgres an aware time.
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


class ObjectPartOut(BaseModel):
    id: int
    index: int = Field(description="the part's position within its object")
    superquadric: SuperquadricOut
    n_faces: int = Field(description="faces of the object's mesh in this part")
    n_grasps: int = Field(description="stored grasps of this part")


class ObjectDetailOut(ObjectOut):
    parts: list[ObjectPartOut]


class StoredObjectOut(BaseModel):
    object: ObjectOut
    parts: list[ObjectPartOut]
    stored_before: bool = Field(
        False,
        description="true when these exact bytes were already stored: the answer is the stored object "
        "(its name and category as first given; the ones sent now are ignored) and nothing new is stored",
    )
    warnings: list[str] = Field(
        default_factory=list, description="sentences about a usable but suspicious mesh (e.g. its unit)"
    )


class PartOut(ObjectPartOut):
    object_id: int


class PartDetailOut(PartOut):
    grasps: list[StoredGraspOut]
    tags: list[str] = Field(default_factory=list, description="v2: user tags of the part")


class SegmentPartOut(BaseModel):
    index: int
    superquadric: SuperquadricOut
    n_faces: int


class ObservedOut(BaseModel):
    """What a cloud or depth image gave: the points sent, the object's (thinned) points, the plane."""

    points: int = Field(description="points in the cloud (or pixels with a reading)")
    object_points: list[Vec3] = Field(description="the object's points, one per range-image pixel")
    support_plane: list[float] = Field(description="[a, b, c, d], (a, b, c) toward the object")
    parts: int = Field(description="superquadric parts completing the unseen side")
    clusters: int = Field(description="clusters standing on the plane; grasps are for the largest")


class SegmentOut(BaseModel):
    parts: list[SegmentPartOut]
    labels: list[int] = Field(
        description="part index of every face of the uploaded mesh, in upload order; -1 for a face gtp "
        "dropped as degenerate (zero area) or as a duplicate of another face (for a cloud or a depth "
        "image: of every point of observed.object_points, and a part's n_faces counts its points)"
    )
    watertight: bool
    warnings: list[str] = Field(
        default_factory=list, description="sentences about a usable but suspicious mesh (e.g. its unit)"
    )
    observed: ObservedOut | None = Field(default=None, description="only for a cloud or a depth image")


class PlanStats(BaseModel):
    attempted: int = Field(description="grasps tried (for /transfer: stored grasps carried over)")
    valid: int = Field(description="of those, the ones that came out valid")
    timing_ms: dict[str, float] = Field(description="milliseconds per stage, and 'total'")


class RobotPlanStats(PlanStats):
    prior: str | None = Field(
        None,
        description="with rank_by=predicted_success: 'learned' (the stored trials' success model rated the "
        "grasps) or 'robust_quality'",
    )
    antipodal: int = Field(description="antipodal candidate pairs among those attempted")
    collision_rejected: int = Field(description="antipodal pairs with no collision-free approach")
    jaw_rejected: int = Field(
        description="pairs with a free approach whose jaws, closed along it, meet other material first"
    )


class PlannedGraspOut(GraspOut):
    predicted_success: float | None = Field(
        None,
        description="with rank_by=predicted_success: the probability the grasp holds by the success model "
        "the stored trials teach (stats.prior 'learned'), else its robust quality (clipped to [0.01, 0.99])",
    )


class PlanOut(BaseModel):
    grasps: list[PlannedGraspOut]
    stats: RobotPlanStats
    watertight: bool
    warnings: list[str] = Field(
        default_factory=list, description="sentences about a usable but suspicious mesh (e.g. its unit)"
    )
    observed: ObservedOut | None = Field(default=None, description="only for a cloud or a depth image")


class GripperBoxOut(BaseModel):
    name: str
    extents: Vec3
    centre: Vec3 = Field(description="box centre in the gripper frame")


class GripperOut(BaseModel):
    name: str
    max_opening: float
    finger_thickness: float
    finger_width: float
    finger_z: list[float]
    palm_min: Vec3
    palm_max: Vec3
    centre_depth: float
    boxes_at_max_opening: list[GripperBoxOut] = Field(
        description="the v2 box envelope of the hand; collision and contacts use the hand's link meshes"
    )
    hand: str | None = Field(None, description="the robot description the hand is modelled by")
    description: str | None = Field(None, description="where the description comes from")
    frame: str | None = Field(None, description="how the gripper frame relates to the description's own")
    base_link: str | None = None
    finger_joint: str | None = None
    pad_links: list[str] | None = None
    open: float | None = Field(None, description="finger joint value at the largest opening")
    closed: float | None = Field(None, description="finger joint value at the smallest opening")
    min_opening: float | None = None
    tcp_depth: dict[str, float] | None = Field(
        None, description="z of the TCP (the pads' midpoint) from the flange at the open and closed widths"
    )
    links: list[str] | None = Field(None, description="links with collision geometry")
    max_force: float | None = Field(None, description="grip force in newtons")
    joint_values: list[dict[str, float]] | None = Field(
        None, description="the finger joint value and TCP depth for pad separations from open to closed"
    )


class GrippersOut(BaseModel):
    default: str
    grippers: list[GripperOut]


class EvaluatedGraspOut(BaseModel):
    pose: Pose
    contacts: list[Vec3] | None = Field(description="where the closing jaws meet the surface; null: nothing")
    normals: list[Vec3] | None
    width: float
    collision_free: bool
    quality: float
    robust_quality: float
    valid: bool
    opening: float | None = Field(None, description="the pre-grasp pad separation the pose was checked with")


class EvaluateOut(BaseModel):
    grasps: list[EvaluatedGraspOut]
    watertight: bool


class SimulatedPoseOut(BaseModel):
    success: bool = Field(description="the object stayed in the hand (with trials > 1: in most trials)")
    closed: bool = Field(
        description="the fingers closed on the object (both touch it, the pads did not meet)"
    )
    start_collision: bool = Field(description="the open hand already overlapped the object at the pose")
    slip_m: float | None = Field(description="move of the held point relative to the hand; null: not closed")
    turn_deg: float | None = Field(description="turn of the object in the hand, degrees; null: not closed")
    successes: int | None = Field(None, description="with trials > 1: trials in which the object stayed")
    trials: int | None = Field(None, description="with trials > 1: trials of this pose")


class SimulateStatsOut(BaseModel):
    engine: Literal["mujoco", "pybullet"]
    protocol: str = Field(description="'acronym' (close, gravity along the approach, lift, shake) or 'shake'")
    ms_per_trial: float = Field(description="wall time per trial, milliseconds")
    trials: int = Field(description="trials run in all (poses times trials)")
    hulls: int = Field(description="convex hulls of the object's collision shape")
    seconds: float = Field(description="wall time of the trials, seconds")


class SimulateOut(BaseModel):
    results: list[SimulatedPoseOut]
    stats: SimulateStatsOut


class ExportGraspOut(BaseModel):
    id: int
    part_id: int
    part_index: int
    pose: Pose | None
    contacts: list[Vec3]
    normals: list[Vec3]
    width: float
    quality: float
    robust_quality: float | None
    gripper: GripperLabel


class ExportOut(BaseModel):
    object: ObjectOut
    grasps: list[ExportGraspOut]


class MatchOut(BaseModel):
    part_id: int = Field(description="the stored part (GET /parts/{id})")
    object_id: int
    object_name: str
    distance: float = Field(description=DISTANCE)
    size_ratio: float = Field(
        description="the stored part's size over the query part's (cube roots of volumes)"
    )
    fit_share: float = Field(
        description="share of the stored part's grasps whose opening fits the gripper once mapped onto "
        "the query part"
    )
    note: str | None = Field(description="why the match is a poor fit (size or gripper), or null")


class TransferPartOut(SegmentPartOut):
    matches: list[MatchOut] = Field(description="the most similar stored parts, most alike first")


class OutcomeCounts(BaseModel):
    trials: int
    successes: int


class FidelityOut(BaseModel):
    turn_deg: float = Field(
        description="angle between the landed jaw axis and the source grasp's axis mapped through the "
        "part alignment, degrees"
    )
    shift_m: float = Field(description="distance between the landed and the mapped grasp centre, metres")


class TransferGraspOut(GraspOut):
    model_config = _examples(
        {
            **GRASP_EXAMPLE,
            "query_part": 0,
            "origin": "transferred",
            "source_part_id": 3,
            "source_grasp_id": 117,
            "fidelity": {"turn_deg": 2.5, "shift_m": 0.001},
        }
    )

    query_part: int = Field(description="index of the query part the grasp holds (both contacts lie on it)")
    origin: GraspOrigin = Field(
        description="'transferred': carried over from source_grasp_id within 10 degrees and 1 cm of it "
        "as mapped; 'adapted': seeded by source_grasp_id but landed further away, so what was known of "
        "the source grasp does not apply to it; 'planned': planned on the query part itself because "
        "nothing stored gave enough valid grasps for this part (sources null)"
    )
    source_part_id: int | None
    source_grasp_id: int | None
    fidelity: FidelityOut | None = Field(
        description="how far the grasp moved from its source; null if planned"
    )
    source_outcomes: OutcomeCounts | None = Field(
        None, description="v2: trials of the source grasp and how many held; null if planned"
    )
    predicted_success: float | None = Field(
        None,
        description="v2: predicted probability the grasp holds, in [0, 1]: a Beta prior of strength 2 whose "
        "mean is the success model the stored trials teach (stats.prior 'learned') or the grasp's robust "
        "quality on the query ('robust_quality'), updated by the source's outcomes weighted by fidelity "
        "(1 when it landed exactly as mapped, 0 at 10 degrees or 1 cm, 0 for adapted and planned grasps)",
    )
    tags: list[str] = Field(
        default_factory=list,
        description="v2: the source grasp's tags and its part's ('adapted' grasps: the part's only)",
    )
    source_category: str | None = Field(None, description="v2: the category of the source object")


class TransferStats(PlanStats):
    faithful: int = Field(description="valid transferred grasps within the fidelity limits")
    planned: int = Field(
        description="returned grasps planned on the query: top-ups of parts that got too few, and when "
        "pooled, those that outranked carried grasps"
    )
    collision_rejected: int = Field(description="landed grasps with no collision-free pose on the query")
    jaw_rejected: int = Field(
        description="landed grasps whose jaws, closed along the free pose, meet other material first"
    )
    rank_by: str | None = Field(
        None,
        description="v2: what ordered the grasps (predicted_success by default once sources have outcomes)",
    )
    prior: str | None = Field(
        None,
        description="v2: the prior mean of predicted_success: 'learned' (the success model the stored trials "
        "teach, GTP_PRIOR) or 'robust_quality'",
    )
    pooled: bool = Field(
        False,
        description="v2: true when the learned success model ranked by predicted_success: grasps planned on "
        "the whole query competed with the carried ones, every grasp rated by the model alone",
    )
    source_categories: dict[str, int] = Field(
        default_factory=dict,
        description="v2: returned carried-over grasps per source object category ('' for none)",
    )
    best_source_category: str | None = Field(
        None, description="v2: the source category of the first returned grasp; null if it was planned"
    )


class TransferOut(BaseModel):
    parts: list[TransferPartOut]
    grasps: list[TransferGraspOut] = Field(description="valid grasps only, best first")
    stats: TransferStats
    watertight: bool
    warnings: list[str] = Field(
        default_factory=list, description="sentences about a usable but suspicious mesh (e.g. its unit)"
    )


class HealthOut(BaseModel):
    model_config = _examples(
        {"status": "ok", "database": "sqlite", "objects": 7, "parts": 19},
        {
            "status": "degraded",
            "database": "sqlite",
            "detail": "the database does not answer; requests that read or write will get 503 until it does",
        },
    )

    status: Literal["ok", "degraded"] = Field(
        description="'ok', or 'degraded' (with status 503) when the database is unavailable"
    )
    database: Literal["sqlite", "postgresql"]
    objects: int | None = Field(None, description="stored objects; absent when degraded")
    parts: int | None = Field(None, description="stored parts; absent when degraded")
    detail: str | None = Field(None, description="when degraded: what is wrong")


class Problem(BaseModel):
    """application/problem+json (RFC 9457): every error answer."""

    model_config = _examples(
        {
            "type": "https://gtp.dev/problems/invalid-mesh",
            "title": "Unusable mesh",
            "status": 422,
            "detail": "the mesh is flat (zero volume); upload a solid object",
        }
    )

    type: str = Field(description="a URI naming the kind of problem")
    title: str = Field(description="a short summary of the kind of problem")
    status: int = Field(description="the HTTP status code")
    detail: str = Field(description="what went wrong with this request and what to change")


PROBLEM_TEXT = {
    401: "the write needs 'Authorization: Bearer <key>' (the server's GTP_API_KEY), or the key is wrong",
    404: "no object or part has that id",
    409: "the name is taken, or what is named is still in use (the detail says which)",
    413: "the upload is over GTP_MAX_UPLOAD_BYTES",
    415: "the mesh format is not one of stl, obj, ply, off, glb",
    422: "a field is missing or out of range, or the mesh is empty, broken, degenerate or has too many faces",
    503: "the server cannot answer now: every worker is busy, the request ran over its time budget, or the "
    "database does not answer; retry after the Retry-After seconds",
}


def problem_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """The OpenAPI `responses` of the error codes a route can give, each an application/problem+json."""
    return {
        code: {
            "model": Problem,
            "description": PROBLEM_TEXT[code],
            "content": {"application/problem+json": {}},
        }
        for code in codes
    }


# ---- grasp knowledge (v2) -------------------------------------------------------------------------
class GraspDetailOut(StoredGraspOut):
    part_id: int
    object_id: int
    outcomes: OutcomeCounts
    success_estimate: float = Field(
        description="posterior mean of success: Beta prior of strength 2 with mean the robust quality "
        "(0.5 when unknown), updated by the outcomes"
    )


class OutcomeIn(BaseModel):
    success: bool = Field(strict=True, description="the grasp held")
    source: str = Field(min_length=1, max_length=100, description="'robot', 'simulation', a dataset's name")
    note: str | None = Field(None, max_length=2000)


class TagsIn(BaseModel):
    tags: list[str] = Field(max_length=32, description="words such as 'handle', 'pour', 'avoid'")


class TagsOut(BaseModel):
    tags: list[str]


class RefusedOut(BaseModel):
    index: int
    reason: str


class ImportOut(BaseModel):
    grasp_ids: list[int | None] = Field(description="per given grasp, in order: its id, null if refused")
    stored: int = Field(description="grasps newly stored")
    existing: int = Field(description="given poses equal to a stored grasp of the object (labels added)")
    outcomes: int = Field(description="labels recorded as outcomes")
    refused: list[RefusedOut]
