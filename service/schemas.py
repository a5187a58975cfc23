"""JSON shapes of the HTTP contract (shared/API.md), used for responses and the /docs page."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, Field

Vec3 = list[float]


class SuperquadricOut(BaseModel):
    shape: list[float] = Field(description="[e1, e2]")
    scale: list[float] = Field(description="[a1, a2, a3], metres")
    euler: list[float] = Field(description="extrinsic xyz Euler angles, radians in [0, 2 pi)")
    rotation: list[list[float]] = Field(description="3x3 rotation by rows, part frame to mesh frame")
    translation: Vec3


class GraspOut(BaseModel):
    contacts: list[Vec3]
    normals: list[Vec3]
    width: float
    quality: float


class StoredGraspOut(GraspOut):
    id: int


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


class PartOut(ObjectPartOut):
    object_id: int


class PartDetailOut(PartOut):
    grasps: list[StoredGraspOut]


class SegmentPartOut(BaseModel):
    index: int
    superquadric: SuperquadricOut
    n_faces: int


class SegmentOut(BaseModel):
    parts: list[SegmentPartOut]
    labels: list[int] = Field(description="part index of every face of the uploaded mesh")
    watertight: bool


class PlanStats(BaseModel):
    attempted: int
    valid: int
    timing_ms: dict[str, float]


class PlanOut(BaseModel):
    grasps: list[GraspOut]
    stats: PlanStats
    watertight: bool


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


class TransferStats(PlanStats):
    faithful: int = Field(description="valid transferred grasps within the fidelity limits")
    planned: int = Field(description="grasps planned on the query to top up parts that got too few")


class TransferOut(BaseModel):
    parts: list[TransferPartOut]
    grasps: list[TransferGraspOut]
    stats: TransferStats
    watertight: bool


class HealthOut(BaseModel):
    status: str
    database: str
    objects: int
    parts: int


class Problem(BaseModel):
    type: str
    title: str
    status: int
    detail: str
