"""Stored rows and gtp values rendered as the JSON of the HTTP contract."""

from __future__ import annotations

from typing import Any

import numpy as np

from service.store import repositories
from service.store.models import ObjectRow, PartRow
from service.transfer import ORIGINS, PLANNED, TransferOutcome


def superquadric_view(sq: Any) -> dict[str, Any]:
    return sq.to_dict()


def grasp_views(grasps: Any) -> list[dict[str, Any]]:
    """One JSON grasp per row of a gtp Grasps."""
    contacts, normals = grasps.contacts.tolist(), grasps.normals.tolist()
    width, quality = grasps.width.tolist(), grasps.quality.tolist()
    return [
        {"contacts": c, "normals": n, "width": w, "quality": q}
        for c, n, w, q in zip(contacts, normals, width, quality, strict=True)
    ]


def object_view(row: ObjectRow) -> dict[str, Any]:
    return {
        "id": row.id,
        "name": row.name,
        "category": row.category,
        "sha256": row.sha256,
        "n_faces": row.n_faces,
        "format": row.format,
        "watertight": row.watertight,
        "created_at": row.created_at,
    }


def object_part_view(row: PartRow) -> dict[str, Any]:
    return {
        "id": row.id,
        "index": row.index,
        "superquadric": superquadric_view(repositories.superquadric_of(row)),
        "n_faces": row.n_faces,
        "n_grasps": row.n_grasps,
    }


def object_detail_view(row: ObjectRow) -> dict[str, Any]:
    return {**object_view(row), "parts": [object_part_view(p) for p in row.parts]}


def stored_object_view(row: ObjectRow) -> dict[str, Any]:
    return {"object": object_view(row), "parts": [object_part_view(p) for p in row.parts]}


def part_view(row: PartRow) -> dict[str, Any]:
    return {**object_part_view(row), "object_id": row.object_id}


def part_detail_view(row: PartRow) -> dict[str, Any]:
    grasps = [
        {
            "id": g.id,
            "contacts": np.reshape(g.contacts, (2, 3)).tolist(),
            "normals": np.reshape(g.normals, (2, 3)).tolist(),
            "width": g.width,
            "quality": g.quality,
        }
        for g in row.grasps
    ]
    return {**part_view(row), "grasps": grasps}


def segment_view(segmentation: Any, watertight: bool) -> dict[str, Any]:
    return {
        "parts": [
            {"index": p.index, "superquadric": superquadric_view(p.superquadric), "n_faces": p.n_faces}
            for p in segmentation.parts
        ],
        "labels": np.asarray(segmentation.face_labels).tolist(),
        "watertight": watertight,
    }


def plan_view(result: Any, watertight: bool) -> dict[str, Any]:
    return {
        "grasps": grasp_views(result.grasps),
        "stats": {
            "attempted": int(result.attempted),
            "valid": len(result.grasps),
            "timing_ms": result.timing_ms,
        },
        "watertight": watertight,
    }


def transfer_view(outcome: TransferOutcome, watertight: bool) -> dict[str, Any]:
    parts = [
        {
            "index": p.index,
            "superquadric": superquadric_view(p.superquadric),
            "n_faces": p.n_faces,
            "matches": [
                {
                    "part_id": m.part_id,
                    "object_id": m.object_id,
                    "object_name": m.object_name,
                    "distance": m.distance,
                    "size_ratio": m.size_ratio,
                    "fit_share": m.fit_share,
                    "note": m.note,
                }
                for m in matches
            ],
        }
        for p, matches in zip(outcome.segmentation.parts, outcome.matches, strict=True)  # type: ignore[attr-defined]
    ]
    grasps = grasp_views(outcome.grasps)
    for g, q, o, sp, sg, turn, shift in zip(
        grasps,
        outcome.query_part.tolist(),
        outcome.origin.tolist(),
        outcome.source_part_id.tolist(),
        outcome.source_grasp_id.tolist(),
        outcome.turn_deg.tolist(),
        outcome.shift_m.tolist(),
        strict=True,
    ):
        carried = o != PLANNED
        g["query_part"] = q
        g["origin"] = ORIGINS[o]
        g["source_part_id"] = sp if carried else None
        g["source_grasp_id"] = sg if carried else None
        g["fidelity"] = {"turn_deg": turn, "shift_m": shift} if carried else None
    stats = {
        "attempted": outcome.attempted,
        "valid": outcome.valid,
        "faithful": outcome.faithful,
        "planned": int(np.sum(outcome.origin == PLANNED)),
        "timing_ms": outcome.timing_ms,
    }
    return {"parts": parts, "grasps": grasps, "stats": stats, "watertight": watertight}
