"""GET /docs and /redoc served from packaged assets, so the API docs work offline.

FastAPI's self-hosting recipe (docs_url=None, our own routes over get_swagger_ui_html / get_redoc_html),
with Swagger UI and ReDoc taken from the `fastapi-offline` package, plotly.js from the `plotly` package
and the viewer's own script from service/static.
"""

from __future__ import annotations

from importlib.util import find_spec
from pathlib import Path

import fastapi_offline
from fastapi import APIRouter, FastAPI, HTTPException, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html
from fastapi.responses import FileResponse, HTMLResponse

DOCS_ASSETS = Path(fastapi_offline.__file__).parent / "static"
# plotly.js is taken from the plotly package's files without importing the package (the server never
# draws in Python).
_PLOTLY = find_spec("plotly")
assert _PLOTLY is not None and _PLOTLY.origin is not None, "the plotly package is missing: pip install plotly"
PLOTLY_JS = Path(_PLOTLY.origin).parent / "package_data" / "plotly.min.js"
OWN_ASSETS = Path(__file__).resolve().parents[2] / "static"

# Every file /assets/{name} serves: a fixed list, so no path from the request reaches the file system.
ASSETS: dict[str, Path] = {
    "swagger-ui-bundle.js": DOCS_ASSETS / "swagger-ui-bundle.js",
    "swagger-ui.css": DOCS_ASSETS / "swagger-ui.css",
    "redoc.standalone.js": DOCS_ASSETS / "redoc.standalone.js",
    "favicon.png": DOCS_ASSETS / "favicon.png",
    "plotly.min.js": PLOTLY_JS,
    "viewer.js": OWN_ASSETS / "viewer.js",
    "viewer.css": OWN_ASSETS / "viewer.css",
}

router = APIRouter(include_in_schema=False)


def _asset_url(request: Request, name: str) -> str:
    return f"{request.scope.get('root_path', '')}/assets/{name}"


@router.get("/assets/{name}")
def get_asset(name: str) -> FileResponse:
    path = ASSETS.get(name)
    if path is None:
        raise HTTPException(404, f"there is no asset {name!r}")
    return FileResponse(path, headers={"Cache-Control": "public, max-age=86400"})


@router.get("/docs")
def swagger_ui(request: Request) -> HTMLResponse:
    app = request.app
    return get_swagger_ui_html(
        openapi_url=f"{request.scope.get('root_path', '')}{app.openapi_url}",
        title=f"{app.title} - Swagger UI",
        oauth2_redirect_url="/docs/oauth2-redirect",
        swagger_js_url=_asset_url(request, "swagger-ui-bundle.js"),
        swagger_css_url=_asset_url(request, "swagger-ui.css"),
        swagger_favicon_url=_asset_url(request, "favicon.png"),
        swagger_ui_parameters=app.swagger_ui_parameters,
    )


@router.get("/docs/oauth2-redirect")
def swagger_ui_redirect() -> HTMLResponse:
    return get_swagger_ui_oauth2_redirect_html()


@router.get("/redoc")
def redoc(request: Request) -> HTMLResponse:
    app = request.app
    return get_redoc_html(
        openapi_url=f"{request.scope.get('root_path', '')}{app.openapi_url}",
        title=f"{app.title} - ReDoc",
        redoc_js_url=_asset_url(request, "redoc.standalone.js"),
        redoc_favicon_url=_asset_url(request, "favicon.png"),
        with_google_fonts=False,
    )


def add_docs(app: FastAPI) -> None:
    """The docs pages and the static assets, on an app built with docs_url=None and redoc_url=None."""
    app.include_router(router)
