"""What routes share: the service, the write-key check, the upload reader and the common form fields."""

from __future__ import annotations

import hmac
from typing import Annotated, Literal

from fastapi import Depends, File, Form, Request, UploadFile

from gtp.meshio import LoadedMesh
from service import usecases
from service.errors import PayloadTooLarge, Unauthorized
from service.usecases import Service

READ_CHUNK = 1 << 20

MeshField = Annotated[UploadFile, File(description="the mesh file: .stl .obj .ply .off or .glb")]
FormatField = Annotated[
    str | None, Form(alias="format", description="mesh format when the file name has no extension")
]
WidthField = Annotated[
    float | None,
    Form(gt=0, le=2.0, description="largest jaw opening, metres; overrides the gripper's (default 0.085)"),
]
MuField = Annotated[float, Form(gt=0, le=10.0, description="Coulomb friction coefficient")]
GripperField = Annotated[
    str | None,
    Form(
        description="a preset name (GET /grippers: 'franka', 'robotiq-2f85') or a JSON object describing "
        "a parallel-jaw gripper; default robotiq-2f85"
    ),
]
RankByField = Annotated[
    Literal["quality", "robust_quality"],
    Form(description="order of the returned grasps: 'quality' (v1 order) or 'robust_quality'"),
]


def get_service(request: Request) -> Service:
    return request.app.state.service


Svc = Annotated[Service, Depends(get_service)]


def require_key(request: Request) -> None:
    """Nothing when the server has no GTP_API_KEY or the request carries it as a bearer token."""
    key = request.app.state.service.settings.api_key
    if not key:
        return
    scheme, _, token = request.headers.get("authorization", "").partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        raise Unauthorized(
            "this write needs the header 'Authorization: Bearer <key>' (the server's GTP_API_KEY)"
        )
    if not hmac.compare_digest(token.strip().encode(), key.encode()):
        raise Unauthorized("the bearer key is wrong; send the server's GTP_API_KEY")


def read_upload(service: Service, upload: UploadFile, file_format: str | None) -> tuple[bytes, str]:
    """The upload's bytes and format; the format is checked before any byte is read."""
    fmt = usecases.mesh_format(upload.filename, file_format)
    limit = service.settings.max_upload_bytes
    chunks, size = [], 0
    while chunk := upload.file.read(READ_CHUNK):
        size += len(chunk)
        if size > limit:
            raise PayloadTooLarge(
                f"the mesh file is over {limit} bytes (GTP_MAX_UPLOAD_BYTES); "
                "send a smaller or simplified mesh"
            )
        chunks.append(chunk)
    return b"".join(chunks), fmt


def load_upload(service: Service, upload: UploadFile, file_format: str | None) -> tuple[bytes, LoadedMesh]:
    """The upload's bytes and the cleaned mesh in them, or a 4xx error saying what to change."""
    data, fmt = read_upload(service, upload, file_format)
    return data, usecases.read_mesh(service, data, fmt)
