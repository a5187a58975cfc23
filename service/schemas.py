"""JSON shapes of the HTTP contract (shared/API.md), used for responses and the /docs page."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, Field

Vec3 = list[float]


class SuperquadricOut(BaseModel):
    shape: list[float] = Field(description="[e1, e2]")
    scale: list[float] = Field(description="[a1, a2, a3], metres")
    euler: list[float] = Field(description="extrinsic xyz Euler angles, radians in [0, 2 pi)")
    rotation: list[list[float]] = Field(description="3x3 rotation by rows, part frame to mesh frame")
    translation: Vec3


Pose = list[list[float]]


class GraspOut(BaseModel):
    contacts: list[Vec3]
    normals: list[Vec3]
    width: float
    quality: float
    pose: Pose | None = Field(
        None,
        description="v2: the gripper frame in the mesh frame, 4x4 by rows (z approach, x closing through "
        "both contacts, grasp centre at their midpoint); the opened gripper there misses the object",
    )
    approach: Vec3 | None = Field(None, description="v2: the approach direction, the pose's z axis")
    robust_quality: float | None = Field(
        None, description="v2: probability of force closure under pose and friction noise, in [0, 1]"
    )
    collision_free: bool | None = Field(None, description="v2: the opened gripper at pose misses the object")


GripperLabel = str | dict[str, Any] | None


class StoredGraspOut(GraspOut):
    id: int
    clearance: float | None = Field(
        None, description="v2: lower bound on the opened gripper's distance to the object, metres"
    )
    gripper: GripperLabel = Field(
        None, description="v2: the gripper the grasp was planned for: a preset name or its JSON object"
    )
    tags: list[str] = Field(default_factory=list, description="v2: user tags of the grasp")


class ObjectOut(BaseModel):
    id: int
    name: str
    category: str | None
    sha256: str
    n_faces: int
    format: str
    watertight: bool
    created_at: datetime | None = None


class ObjectPartOut(BaseModel):
    id: int
    index: int
    superquadric: SuperquadricOut
    n_faces: int
    n_grasps: int


class ObjectDetailOut(ObjectOut):
    parts: list[ObjectPartOut]


class StoredObjectOut(BaseModel):
    object: ObjectOut
    parts: list[ObjectPartOut]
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


class SegmentOut(BaseModel):
    parts: list[SegmentPartOut]
    labels: list[int] = Field(description="part index of every face of the uploaded mesh")
    watertight: bool
    warnings: list[str] = Field(
        default_factory=list, description="sentences about a usable but suspicious mesh (e.g. its unit)"
    )


class PlanStats(BaseModel):
    attempted: int
    valid: int
    timing_ms: dict[str, float]


class RobotPlanStats(PlanStats):
    antipodal: int = Field(description="antipodal candidate pairs among those attempted")
    collision_rejected: int = Field(description="antipodal pairs with no collision-free approach")
    jaw_rejected: int = Field(
        description="pairs with a free approach whose jaws, closed along it, meet other material first"
    )


class PlanOut(BaseModel):
    grasps: list[GraspOut]
    stats: RobotPlanStats
    watertight: bool
    warnings: list[str] = Field(
        default_factory=list, description="sentences about a usable but suspicious mesh (e.g. its unit)"
    )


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
    boxes_at_max_opening: list[GripperBoxOut]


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


class EvaluateOut(BaseModel):
    grasps: list[EvaluatedGraspOut]
    watertight: bool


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
    part_id: int
    object_id: int
    object_name: str
    distance: float
    size_ratio: float = Field(
        description="the stored part's size over the query part's (cube roots of volumes)"
    )
    fit_share: float = Field(
        description="share of the stored part's grasps whose opening fits the gripper once mapped onto "
        "the query part"
    )
    note: str | None = Field(description="why the match is a poor fit (size or gripper), or null")


class TransferPartOut(SegmentPartOut):
    matches: list[MatchOut]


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
    query_part: int = Field(description="the query part both contacts lie on")
    origin: Literal["transferred", "adapted", "planned"] = Field(
        description="'transferred': carried over from source_grasp_id within 10 degrees and 1 cm of it "
        "as mapped; 'adapted': seeded by source_grasp_id but landed further away, so what was known of "
        "the source grasp does not apply to it; 'planned': planned on the query part itself"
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
        description="v2: predicted probability the grasp holds, in [0, 1]: its robust quality on the query "
        "as a Beta prior of strength 2, updated by the source's outcomes weighted by fidelity (1 when it "
        "landed exactly as mapped, 0 at 10 degrees or 1 cm, 0 for adapted and planned grasps)",
    )
    tags: list[str] = Field(
        default_factory=list,
        description="v2: the source grasp's tags and its part's ('adapted' grasps: the part's only)",
    )
    source_category: str | None = Field(None, description="v2: the category of the source object")


class TransferStats(PlanStats):
    faithful: int = Field(description="valid transferred grasps within the fidelity limits")
    planned: int = Field(description="grasps planned on the query to top up parts that got too few")
    collision_rejected: int = Field(description="landed grasps with no collision-free pose on the query")
    jaw_rejected: int = Field(
        description="landed grasps whose jaws, closed along the free pose, meet other material first"
    )
    rank_by: str | None = Field(
        None,
        description="v2: what ordered the grasps (predicted_success by default once sources have outcomes)",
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
    grasps: list[TransferGraspOut]
    stats: TransferStats
    watertight: bool
    warnings: list[str] = Field(
        default_factory=list, description="sentences about a usable but suspicious mesh (e.g. its unit)"
    )


class HealthOut(BaseModel):
    status: str = Field(description="'ok', or 'degraded' (with status 503) when the database is unavailable")
    database: str
    objects: int | None = Field(None, description="stored objects; absent when degraded")
    parts: int | None = Field(None, description="stored parts; absent when degraded")
    detail: str | None = Field(None, description="when degraded: what is wrong")


class Problem(BaseModel):
    type: str
    title: str
    status: int
    detail: str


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
