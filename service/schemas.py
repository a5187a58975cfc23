"""JSON shapes of the HTTP contract (shared/API.md), used for responses and the /docs page."""

from __future__ import annotations

from datetime import datetime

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
    warnings: list[str] = Field(
        default_factory=list, description="sentences about a usable but suspicious mesh (e.g. its unit)"
    )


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
    warnings: list[str] = Field(
        default_factory=list, description="sentences about a usable but suspicious mesh (e.g. its unit)"
    )


class PlanStats(BaseModel):
    attempted: int
    valid: int
    timing_ms: dict[str, float]


class PlanOut(BaseModel):
    grasps: list[GraspOut]
    stats: PlanStats
    watertight: bool
    warnings: list[str] = Field(
        default_factory=list, description="sentences about a usable but suspicious mesh (e.g. its unit)"
    )


class MatchOut(BaseModel):
    part_id: int
    object_id: int
    object_name: str
    distance: float


class TransferPartOut(SegmentPartOut):
    matches: list[MatchOut]


class TransferGraspOut(GraspOut):
    query_part: int
    origin: str = Field(description="'transferred' or 'planned'")
    source_part_id: int | None
    source_grasp_id: int | None


class TransferOut(BaseModel):
    parts: list[TransferPartOut]
    grasps: list[TransferGraspOut]
    stats: PlanStats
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
