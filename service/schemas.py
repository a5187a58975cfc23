"""JSON shapes of the HTTP contract (shared/API.md), used for responses and the /docs page."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Pair = Annotated[list[Vec3], Field(min_length=2, max_length=2)]
Rows3 = Annotated[list[Vec3], Field(min_length=3, max_length=3)]

MeshFormat = Literal["stl", "obj", "ply", "off", "glb"]
TransferMethod = Literal["gtp", "paper"]
GraspOrigin = Literal["transferred", "planned"]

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


class GraspOut(BaseModel):
    model_config = _examples(GRASP_EXAMPLE)

    contacts: Pair = Field(description="the two jaw contacts [[x, y, z], [x, y, z]] on the mesh's surface, m")
    normals: Pair = Field(description="outward unit normals of the faces the two contacts lie on")
    width: float = Field(description="|c2 - c1|: the jaw opening this grasp needs, metres")
    quality: float = Field(ge=0, le=1, description=QUALITY)


class StoredGraspOut(GraspOut):
    model_config = _examples({**GRASP_EXAMPLE, "id": 117})

    id: int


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
    attempted: int = Field(description="grasps tried (for /transfer: stored grasps carried over)")
    valid: int = Field(description="of those, the ones that came out valid")
    timing_ms: dict[str, float] = Field(description="milliseconds per stage, and 'total'")


class PlanOut(BaseModel):
    grasps: list[GraspOut]
    stats: PlanStats
    watertight: bool


class MatchOut(BaseModel):
    part_id: int = Field(description="the stored part (GET /parts/{id})")
    object_id: int
    object_name: str
    distance: float = Field(description=DISTANCE)


class TransferPartOut(SegmentPartOut):
    matches: list[MatchOut] = Field(description="the most similar stored parts, most alike first")


class TransferGraspOut(GraspOut):
    model_config = _examples(
        {
            **GRASP_EXAMPLE,
            "query_part": 0,
            "origin": "transferred",
            "source_part_id": 3,
            "source_grasp_id": 117,
        }
    )

    query_part: int = Field(description="index of the query part the grasp holds")
    origin: GraspOrigin = Field(
        description="'transferred': carried over from stored grasp `source_grasp_id`; 'planned': planned on "
        "the query because nothing stored gave a valid grasp for this part (sources null)"
    )
    source_part_id: int | None
    source_grasp_id: int | None


class TransferOut(BaseModel):
    parts: list[TransferPartOut]
    grasps: list[TransferGraspOut] = Field(description="valid grasps only, best first")
    stats: PlanStats
    watertight: bool


class HealthOut(BaseModel):
    model_config = _examples({"status": "ok", "database": "sqlite", "objects": 7, "parts": 19})

    status: Literal["ok"]
    database: Literal["sqlite", "postgresql"]
    objects: int
    parts: int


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
    413: "the upload is over GTP_MAX_UPLOAD_BYTES",
    415: "the mesh format is not one of stl, obj, ply, off, glb",
    422: "a field is missing or out of range, or the mesh is empty, broken, degenerate or has too many faces",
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
