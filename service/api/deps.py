"""What routes share: the service, the write-key check, admission, the upload reader and the common
form fields with their validation."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated, Literal

from fastapi import Depends, File, Form, Path, Query, Request, UploadFile
from pydantic import AfterValidator, Field

from gtp.meshfile import LoadedMesh
from service.api.gate import check_key
from service.api.schemas import TransferMethod
from service.app import usecases
from service.app.usecases import Service
from service.errors import PayloadTooLarge

READ_CHUNK = 1 << 20
# Ids are 32-bit integers on Postgres (int4 keys); larger ones cannot name a stored row on either database.
MAX_ID = 2**31 - 1


def _no_nul(value: str | None) -> str | None:
    if value is not None and "\x00" in value:
        raise ValueError("must not contain NUL (\\x00) characters; remove them")
    return value


NoNul = AfterValidator(_no_nul)

MeshField = Annotated[UploadFile, File(description="the mesh file: .stl .obj .ply .off or .glb")]
OptionalMeshField = Annotated[
    UploadFile | None,
    File(description="the mesh file: .stl .obj .ply .off or .glb (or send a 'cloud' or a 'depth' image)"),
]
FormatField = Annotated[
    str | None, Form(alias="format", description="mesh format when the file name has no extension")
]
WidthField = Annotated[
    float | None,
    Form(gt=0, le=2.0, description="largest jaw opening, metres; overrides the gripper's (default 0.085)"),
]
MuField = Annotated[float, Form(gt=0, le=10.0, description="Coulomb friction coefficient")]
SupportPlaneField = Annotated[
    str | None,
    Form(
        max_length=500,
        description="v3: JSON [a, b, c, d], the plane a*x + b*y + c*z + d = 0 the object stands on, with "
        "(a, b, c) pointing to the object's side; no part of the hand may cross it (for a cloud or a depth "
        "image, default: the dominant plane under the object is found)",
    ),
]
GripperField = Annotated[
    str | None,
    Form(
        description="a preset name (GET /grippers: 'franka', 'robotiq-2f85'), a hand stored with POST "
        "/grippers, or a JSON object describing a parallel-jaw gripper; default robotiq-2f85"
    ),
]
RankByField = Annotated[
    Literal["quality", "robust_quality", "predicted_success"],
    Form(
        description="order of the returned grasps: 'quality' (v1 order), 'robust_quality', or "
        "'predicted_success': 2n grasps are planned and the n the stored trials' success model rates best "
        "are returned (GTP_PRIOR=learned, once it has 50 tried grasps on 2 objects; robust quality before)"
    ),
]
TransferRankByField = Annotated[
    Literal["quality", "robust_quality", "predicted_success"] | None,
    Form(
        description="order of the returned grasps: 'quality' (v1 order), 'robust_quality' or "
        "'predicted_success'; default predicted_success once some source grasp has outcomes, else quality"
    ),
]
TaskField = Annotated[
    str | None,
    Form(
        max_length=50,
        description="keep only grasps whose source grasp or part carries this tag; no planned top-up",
    ),
    NoNul,
]
NameField = Annotated[
    str,
    Form(
        min_length=1,
        max_length=200,
        description="required: the object's name; kept from the first upload when the same bytes come again",
    ),
    NoNul,
]
CategoryField = Annotated[str | None, Form(max_length=100), NoNul]
CategoryQuery = Annotated[str | None, Query(max_length=100), NoNul]
ObjectId = Annotated[int, Path(ge=1, le=MAX_ID, description="a stored object's id")]
PartId = Annotated[int, Path(ge=1, le=MAX_ID, description="a stored part's id")]
Offset = Annotated[int, Query(ge=0, le=MAX_ID)]
TopKField = Annotated[int, Form(ge=1, le=100, description="stored parts matched per query part")]
MaxGraspsField = Annotated[int, Form(ge=1, le=10_000, description="most grasps returned")]
MethodField = Annotated[
    TransferMethod,
    Form(
        description="'gtp' (default): parts aligned by surface registration, jaws landed and "
        "re-optimised for antipodality; 'paper': the study's superquadric-frame transfer"
    ),
]
ExcludedIds = Annotated[
    list[Annotated[int, Field(ge=1, le=MAX_ID)]] | None,
    Form(description="stored object ids left out of the match (repeatable)"),
]


def get_service(request: Request) -> Service:
    return request.app.state.service


Svc = Annotated[Service, Depends(get_service)]


def require_key(request: Request) -> None:
    """Nothing when the server has no GTP_API_KEY or the request carries it as a bearer token.

    service.api.gate.KeyGate refuses such requests before their body is read; this is the same check
    where a route declares it."""
    check_key(request.headers.get("authorization"), request.app.state.service.settings.api_key)


def heavy_slot(request: Request) -> Iterator[None]:
    """Hold one of the GTP_WORKERS slots while the route computes (503 when none comes in time)."""
    with request.app.state.admission.slot():
        yield


# One Depends object, declared by every heavy route: the slot is released when the route returns.
HEAVY = Depends(heavy_slot, scope="function")


def read_upload(service: Service, upload: UploadFile, file_format: str | None) -> tuple[bytes, str]:
    """The upload's bytes and format; the format is checked before any byte is read."""
    fmt = usecases.mesh_format(upload.filename, file_format)
    limit = service.settings.max_upload_bytes
    advice = f"the mesh file is over {limit} bytes (GTP_MAX_UPLOAD_BYTES); send a smaller or simplified mesh"
    return _read_bounded(upload, limit, advice), fmt


def load_upload(service: Service, upload: UploadFile, file_format: str | None) -> tuple[bytes, LoadedMesh]:
    """The upload's bytes and the cleaned mesh in them, or a 4xx error saying what to change."""
    data, fmt = read_upload(service, upload, file_format)
    return data, usecases.read_mesh(service, data, fmt)


def read_file(service: Service, upload: UploadFile, what: str) -> bytes:
    """The bytes of an uploaded file that is not a mesh, refused past the upload limit as it is read."""
    limit = service.settings.max_upload_bytes
    advice = f"the {what} file is over {limit} bytes (GTP_MAX_UPLOAD_BYTES); send it in parts"
    return _read_bounded(upload, limit, advice)


def _read_bounded(upload: UploadFile, limit: int, advice: str) -> bytes:
    """The upload's bytes, read in chunks and refused (413, with `advice`) as soon as they pass limit."""
    chunks, size = [], 0
    while chunk := upload.file.read(READ_CHUNK):
        size += len(chunk)
        if size > limit:
            raise PayloadTooLarge(advice)
        chunks.append(chunk)
    return b"".join(chunks)
