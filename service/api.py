"""HTTP routes of the contract in shared/API.md. Routes parse and render; use-cases do the work."""

from __future__ import annotations

import hmac
import logging
from typing import Annotated, Any

from fastapi import Depends, FastAPI, File, Form, Query, Request, Response, UploadFile
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from service import usecases, views
from service.errors import PayloadTooLarge, ServiceError, Unauthorized
from service.limits import UploadLimit
from service.schemas import (
    HealthOut,
    ObjectDetailOut,
    ObjectOut,
    PartDetailOut,
    PartOut,
    PlanOut,
    Problem,
    SegmentOut,
    StoredObjectOut,
    TransferOut,
)
from service.settings import Settings
from service.usecases import Service

log = logging.getLogger("gtp.service")

READ_CHUNK = 1 << 20
PROBLEMS: dict[int | str, dict[str, Any]] = {
    code: {"model": Problem, "content": {"application/problem+json": {}}}
    for code in (401, 404, 413, 415, 422)
}

# ---- form fields shared by the endpoints --------------------------------------------------------
MeshField = Annotated[UploadFile, File(description="the mesh file: .stl .obj .ply .off or .glb")]
FormatField = Annotated[
    str | None, Form(alias="format", description="mesh format when the file name has no extension")
]
WidthField = Annotated[float, Form(gt=0, le=2.0, description="largest jaw opening, metres")]
MuField = Annotated[float, Form(gt=0, le=10.0, description="Coulomb friction coefficient")]


def problem_response(
    status: int, title: str, detail: str, type_: str, headers: dict | None = None
) -> JSONResponse:
    """The one rendering of every error: application/problem+json."""
    return JSONResponse(
        {"type": type_, "title": title, "status": status, "detail": detail},
        status_code=status,
        media_type="application/problem+json",
        headers=headers,
    )


def _validation_detail(error: RequestValidationError) -> str:
    parts = []
    for item in error.errors():
        where = ".".join(str(x) for x in item.get("loc", ()) if x not in ("body", "query", "path"))
        parts.append(
            f"field '{where}': {item.get('msg', 'invalid')}" if where else item.get("msg", "invalid")
        )
    return "; ".join(parts) + "; see /docs for the expected fields"


def get_service(request: Request) -> Service:
    return request.app.state.service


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


Svc = Annotated[Service, Depends(get_service)]


def create_app(settings: Settings | None = None, service: Service | None = None) -> FastAPI:
    """The FastAPI application over a migrated database."""
    if service is None:
        service = Service.from_settings(settings or Settings())
    settings = service.settings
    app = FastAPI(
        title="gtp: grasp transfer by parts",
        version="1.0",
        description="Store objects cut into superquadric parts with their grasps, and carry grasps over "
        "to new objects by part similarity. Units are metres, angles radians.",
    )
    app.state.service = service
    app.add_middleware(UploadLimit, max_bytes=settings.max_upload_bytes)

    @app.exception_handler(ServiceError)
    async def _service_error(_request: Request, error: ServiceError) -> JSONResponse:
        headers = {"WWW-Authenticate": "Bearer"} if isinstance(error, Unauthorized) else None
        return problem_response(error.status, error.title, error.detail, error.type, headers)

    @app.exception_handler(RequestValidationError)
    async def _invalid_request(_request: Request, error: RequestValidationError) -> JSONResponse:
        return problem_response(
            422, "Invalid input", _validation_detail(error), "https://gtp.dev/problems/invalid-input"
        )

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(_request: Request, error: StarletteHTTPException) -> JSONResponse:
        return problem_response(
            error.status_code,
            str(error.detail),
            str(error.detail),
            "about:blank",
            getattr(error, "headers", None),
        )

    @app.exception_handler(Exception)
    async def _bug(request: Request, error: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return problem_response(
            500, "Internal error", "the server failed; this is a bug, please report it", "about:blank"
        )

    def read_upload(upload: UploadFile, file_format: str | None) -> tuple[bytes, str]:
        """The upload's bytes and format; the format is checked before any byte is read."""
        fmt = usecases.mesh_format(upload.filename, file_format)
        limit = settings.max_upload_bytes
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

    def load(svc: Service, upload: UploadFile, file_format: str | None):  # -> (bytes, LoadedMesh)
        data, fmt = read_upload(upload, file_format)
        return data, usecases.read_mesh(svc, data, fmt)

    # ---- routes ---------------------------------------------------------------------------------
    @app.get("/health", response_model=HealthOut, tags=["service"])
    def health(svc: Svc) -> dict:
        """Liveness and what is stored."""
        return usecases.health(svc)

    @app.post(
        "/parts",
        response_model=StoredObjectOut,
        status_code=201,
        responses={200: {"description": "the same bytes were already stored"}, **PROBLEMS},
        dependencies=[Depends(require_key)],
        tags=["store"],
    )
    def post_parts(
        svc: Svc,
        response: Response,
        mesh: MeshField,
        name: Annotated[str, Form(min_length=1, max_length=200)],
        category: Annotated[str | None, Form(max_length=100)] = None,
        grasps_per_part: Annotated[int, Form(ge=0, le=1024)] = 64,
        gripper_width: WidthField = 0.085,
        mu: MuField = 0.5,
        file_format: FormatField = None,
    ) -> dict:
        """Segment the mesh, plan grasps per part and store it all (201); the same bytes again: 200."""
        data, loaded = load(svc, mesh, file_format)
        stored = usecases.store_object(
            svc,
            data,
            loaded,
            name=name,
            category=category or None,
            grasps_per_part=grasps_per_part,
            gripper_width=gripper_width,
            mu=mu,
        )
        response.status_code = 201 if stored.created else 200
        return views.stored_object_view(stored.row)

    @app.get("/objects", response_model=list[ObjectOut], tags=["store"])
    def get_objects(
        svc: Svc,
        limit: Annotated[int, Query(ge=1, le=1000)] = 100,
        offset: Annotated[int, Query(ge=0)] = 0,
    ) -> list[dict]:
        """Stored objects, oldest first."""
        return [views.object_view(r) for r in usecases.list_objects(svc, limit=limit, offset=offset)]

    @app.get("/objects/{object_id}", response_model=ObjectDetailOut, responses=PROBLEMS, tags=["store"])
    def get_object(svc: Svc, object_id: int) -> dict:
        """One stored object with its parts."""
        return views.object_detail_view(usecases.get_object(svc, object_id))

    @app.delete(
        "/objects/{object_id}",
        status_code=204,
        responses=PROBLEMS,
        dependencies=[Depends(require_key)],
        tags=["store"],
    )
    def delete_object(svc: Svc, object_id: int) -> Response:
        """Remove the object with its parts and grasps."""
        usecases.delete_object(svc, object_id)
        return Response(status_code=204)

    @app.get("/parts", response_model=list[PartOut], tags=["store"])
    def get_parts(
        svc: Svc,
        limit: Annotated[int, Query(ge=1, le=1000)] = 100,
        offset: Annotated[int, Query(ge=0)] = 0,
        category: str | None = None,
    ) -> list[dict]:
        """Stored parts by id, optionally only those of objects of one category."""
        rows = usecases.list_parts(svc, limit=limit, offset=offset, category=category)
        return [views.part_view(r) for r in rows]

    @app.get("/parts/{part_id}", response_model=PartDetailOut, responses=PROBLEMS, tags=["store"])
    def get_part(svc: Svc, part_id: int) -> dict:
        """One stored part with its grasps."""
        return views.part_detail_view(usecases.get_part(svc, part_id))

    @app.post("/segment", response_model=SegmentOut, responses=PROBLEMS, tags=["compute"])
    def post_segment(svc: Svc, mesh: MeshField, file_format: FormatField = None) -> dict:
        """The mesh's superquadric parts and the part index of every face."""
        _, loaded = load(svc, mesh, file_format)
        return views.segment_view(usecases.segment(svc, loaded.mesh), loaded.watertight)

    @app.post("/grasps", response_model=PlanOut, responses=PROBLEMS, tags=["compute"])
    def post_grasps(
        svc: Svc,
        mesh: MeshField,
        n: Annotated[int, Form(ge=1, le=4096)] = 64,
        gripper_width: WidthField = 0.085,
        mu: MuField = 0.5,
        file_format: FormatField = None,
    ) -> dict:
        """Grasps planned directly on the whole mesh, best quality first."""
        _, loaded = load(svc, mesh, file_format)
        result = usecases.plan(svc, loaded.mesh, n, gripper_width=gripper_width, mu=mu)
        return views.plan_view(result, loaded.watertight)

    @app.post("/transfer", response_model=TransferOut, responses=PROBLEMS, tags=["compute"])
    def post_transfer(
        svc: Svc,
        mesh: MeshField,
        top_k: Annotated[int, Form(ge=1, le=100)] = 3,
        max_grasps: Annotated[int, Form(ge=1, le=10_000)] = 100,
        gripper_width: WidthField = 0.085,
        mu: MuField = 0.5,
        exclude_object_id: Annotated[list[int] | None, Form()] = None,
        method: Annotated[
            str,
            Form(
                description="'gtp' (default): parts aligned by surface registration, jaws landed and "
                "re-optimised for antipodality; 'paper': the study's superquadric-frame transfer"
            ),
        ] = "gtp",
        file_format: FormatField = None,
    ) -> dict:
        """Grasps for the mesh carried over from the most similar stored parts."""
        _, loaded = load(svc, mesh, file_format)
        outcome = usecases.transfer_mesh(
            svc,
            loaded.mesh,
            top_k=top_k,
            max_grasps=max_grasps,
            gripper_width=gripper_width,
            mu=mu,
            exclude_object_ids=exclude_object_id or (),
            method=method,
        )
        return views.transfer_view(outcome, loaded.watertight)

    return app
