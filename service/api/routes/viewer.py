"""HTML viewer pages: GET /view, GET /objects/{id}/view, GET /view/transfer and POST /transfer/view.

Each page embeds one plotly figure (service.api.scene) drawn by plotly.js served from the plotly package,
so the pages work with no network.
"""

from __future__ import annotations

import html
import json
from pathlib import Path
from string import Template
from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse

from service.api import scene
from service.api.bodies import CheckedRoute
from service.api.deps import (
    HEAVY,
    ObjectId,
    Svc,
)
from service.api.routes.compute import TransferFields, transfer_answer, transfer_upload
from service.api.schemas import problem_responses
from service.app import usecases

TEMPLATES = Path(__file__).resolve().parents[2] / "templates"
STORED_NOTE = (
    "Parts are drawn as their fitted superquadric surfaces (the store keeps no mesh) with the part's "
    "stored surface sample as dots. Each grasp is the jaw segment between its contacts, coloured by "
    "quality (0 to 1); grasps that carry a pose also show a gripper outline."
)
TRANSFER_NOTE = (
    "Left: the uploaded mesh with its faces coloured by part, transferred grasps coloured by quality, "
    "grasps adapted from a stored grasp (landed further from it) in purple and grasps planned on the query "
    "(too few stored ones landed on the part) in orange. Right: each query part's best stored match, in the "
    "query part's colour, with the stored grasps that were used as seeds."
)

router = APIRouter(route_class=CheckedRoute, tags=["viewer"])


def _template(name: str) -> Template:
    return Template((TEMPLATES / name).read_text())


def _page(request: Request, title: str, body: str) -> HTMLResponse:
    root = request.scope.get("root_path", "")
    page = _template("page.html").substitute(title=html.escape(title), body=body, root=root)
    return HTMLResponse(page)


def _figure_body(request: Request, figure: dict[str, Any], note: str, details: str = "") -> str:
    # "</" inside the JSON would end the <script> element early.
    embedded = json.dumps(figure, separators=(",", ":")).replace("</", "<\\/")
    root = request.scope.get("root_path", "")
    return _template("figure.html").substitute(
        note=html.escape(note), figure=embedded, details=details, root=root
    )


def _matches_table(request: Request, result: dict[str, Any]) -> str:
    root = request.scope.get("root_path", "")
    rows = []
    for part in result["parts"]:
        for rank, m in enumerate(part["matches"], start=1):
            link = f'<a href="{root}/objects/{m["object_id"]}/view">{html.escape(m["object_name"])}</a>'
            rows.append(
                f"<tr><td>{part['index']}</td><td>{rank}</td><td>{link}</td><td>{m['part_id']}</td>"
                f"<td>{m['distance']:.4f}</td></tr>"
            )
    stats = result["stats"]
    head = (
        f"<p>{len(result['grasps'])} grasps; transferred {stats['valid']} valid of {stats['attempted']} "
        f"attempted in {stats['timing_ms'].get('total', 0):.0f} ms.</p>"
    )
    columns = ("query part", "rank", "stored object", "stored part", "distance")
    table = "<tr>" + "".join(f"<th>{c}</th>" for c in columns) + "</tr>"
    return head + f"<table>{table}{''.join(rows)}</table>"


@router.get("/view", response_class=HTMLResponse, summary="Viewer: the stored objects")
def view_index(request: Request, svc: Svc) -> HTMLResponse:
    """An HTML page listing the stored objects, each linked to its view."""
    root = request.scope.get("root_path", "")
    items = [
        f'<li><a href="{root}/objects/{r.id}/view">{r.id}: {html.escape(r.name)}</a></li>'
        for r in usecases.list_objects(svc, limit=1000, offset=0)
    ]
    empty = "<p>Nothing is stored yet; run <code>gtp demo</code>.</p>"
    body = f"<ul>{''.join(items)}</ul>" if items else empty
    return _page(request, "stored objects", body)


@router.get(
    "/objects/{object_id}/view",
    response_class=HTMLResponse,
    summary="Viewer: a stored object's parts and grasps",
    responses=problem_responses(404, 422, 503),
)
def view_object(request: Request, svc: Svc, object_id: ObjectId) -> HTMLResponse:
    """An HTML page drawing the object's parts, coloured, and its stored grasps by quality."""
    row, parts = usecases.object_for_view(svc, object_id)
    figure = scene.object_figure(row, parts)
    return _page(request, f"{row.name} (object {row.id})", _figure_body(request, figure, STORED_NOTE))


@router.get("/view/transfer", response_class=HTMLResponse, summary="Viewer: upload a mesh to transfer")
def view_transfer_form(request: Request) -> HTMLResponse:
    """An HTML form that posts a mesh to POST /transfer/view."""
    body = _template("transfer_form.html").substitute(root=request.scope.get("root_path", ""))
    return _page(request, "transfer grasps onto a mesh", body)


@router.post(
    "/transfer/view",
    response_class=HTMLResponse,
    summary="Viewer: a transfer drawn",
    responses=problem_responses(413, 415, 422, 503),
    dependencies=[HEAVY],
)
def view_transfer(request: Request, svc: Svc, form: TransferFields) -> HTMLResponse:
    """The fields of POST /transfer; an HTML page with the query parts, matches and grasps drawn."""
    outcome, loaded, opening = transfer_upload(svc, form)
    result = transfer_answer(outcome, loaded, opening).model_dump()
    best = [p["matches"][0]["part_id"] for p in result["parts"] if p["matches"]]
    figure = scene.transfer_figure(
        loaded.mesh.vertices,
        loaded.mesh.faces,
        outcome.segmentation.face_labels,  # type: ignore[attr-defined]
        result,
        usecases.parts_for_view(svc, best),
    )
    title = f"transfer onto {form.mesh.filename or 'the upload'}"
    details = _matches_table(request, result)
    return _page(request, title, _figure_body(request, figure, TRANSFER_NOTE, details))
