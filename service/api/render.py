"""Stored rows and gtp values rendered as the JSON of the HTTP contract."""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from gtp.outcome import ORIGINS, PLANNED, TransferOutcome
from service.store import repositories
from service.store.models import ObjectRow, PartRow, StoredGrasp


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


def posed_grasp_views(grasps: Any, pose: np.ndarray, robust: np.ndarray) -> list[dict[str, Any]]:
    """One v2 JSON grasp per row: a gtp Grasps with (k, 4, 4) collision-free poses and (k,) robust quality."""
    views = grasp_views(grasps)
    for view, p, r in zip(views, pose.tolist(), robust.tolist(), strict=True):
        view["pose"] = p
        view["approach"] = [row[2] for row in p[:3]]
        view["robust_quality"] = r
        view["collision_free"] = True
    return views


def with_opening(view: dict[str, Any], opening: float) -> dict[str, Any]:
    """The view with each grasp's `opening` (API v3): the pre-grasp pad separation it was checked with."""
    for grasp in view["grasps"]:
        grasp["opening"] = round(float(opening), 6)
    return view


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


def stored_grasp_view(g: StoredGrasp) -> dict[str, Any]:
    """A stored grasp with its v2 fields and tags."""
    pose = None if g.pose is None else np.reshape(g.pose, (4, 4))
    return {
        "id": g.id,
        "contacts": np.reshape(g.contacts, (2, 3)).tolist(),
        "normals": np.reshape(g.normals, (2, 3)).tolist(),
        "width": g.width,
        "quality": g.quality,
        "pose": None if pose is None else pose.tolist(),
        "approach": None if pose is None else pose[:3, 2].tolist(),
        "collision_free": None if pose is None else True,
        "robust_quality": g.robust_quality,
        "clearance": g.clearance,
        "gripper": gripper_view(g.gripper),
        "tags": repositories.tags_of(g),
    }


def part_detail_view(row: PartRow) -> dict[str, Any]:
    grasps = [stored_grasp_view(g) for g in row.grasps]
    return {**part_view(row), "grasps": grasps, "tags": repositories.tags_of(row)}


def grasp_detail_view(known: Any) -> dict[str, Any]:
    """GET /grasps/{id}: a service.app.grasp_knowledge.GraspKnowledge."""
    return {
        **stored_grasp_view(known.row),
        "part_id": known.row.part_id,
        "object_id": known.object_id,
        "outcomes": {"trials": known.trials, "successes": known.successes},
        "success_estimate": known.estimate,
        "tags": known.tags,
    }


def import_view(result: Any) -> dict[str, Any]:
    """POST /objects/{id}/grasps: a service.app.grasp_knowledge.ImportResult."""
    return {
        "grasp_ids": result.grasp_ids,
        "stored": result.stored,
        "existing": result.existing,
        "outcomes": result.outcomes,
        "refused": [{"index": i, "reason": r} for i, r in result.refused],
    }


def segment_view(segmentation: Any, loaded: Any) -> dict[str, Any]:
    """POST /segment: the parts, and the part of every uploaded face (-1 where gtp dropped the face as
    degenerate or a duplicate)."""
    return {
        "parts": [
            {"index": p.index, "superquadric": superquadric_view(p.superquadric), "n_faces": p.n_faces}
            for p in segmentation.parts
        ],
        "labels": loaded.input_labels(segmentation.face_labels).tolist(),
        "watertight": loaded.watertight,
    }


def plan_view(
    result: Any,
    watertight: bool,
    rank_by: str = "quality",
    predicted: np.ndarray | None = None,
    prior: str | None = None,
) -> dict[str, Any]:
    """POST /grasps: a gtp RobotPlanResult, ordered by rank_by ('quality' or 'robust_quality'); or with
    (k,) predicted success and the prior that rated it (usecases.RatedPlan), already in that order."""
    robot = result.grasps
    if predicted is None:
        key = robot.robust_quality if rank_by == "robust_quality" else robot.grasps.quality
        robot = robot.take(np.lexsort((-robot.grasps.quality, -key)))
    grasps = posed_grasp_views(robot.grasps, robot.pose, robot.robust_quality)
    if predicted is not None:
        for view, p in zip(grasps, predicted.tolist(), strict=True):
            view["predicted_success"] = p
    stats = result.stats
    return {
        "grasps": grasps,
        "stats": {
            **({"prior": prior} if prior is not None else {}),
            "attempted": int(stats["candidates"]),
            "valid": len(robot),
            "antipodal": int(stats["antipodal"]),
            "collision_rejected": int(stats["collision_rejected"]),
            "jaw_rejected": int(stats["jaw_rejected"]),
            "timing_ms": result.timing_ms,
        },
        "watertight": watertight,
    }


def gripper_view(label: str | None) -> str | dict[str, Any] | None:
    """A stored gripper label as JSON: the preset's name, or the custom gripper's object."""
    return json.loads(label) if label is not None and label.startswith("{") else label


def evaluation_view(evaluation: Any, watertight: bool) -> dict[str, Any]:
    """POST /grasps/evaluate: one entry per given pose, in order."""
    grasps = []
    for i, contacts in enumerate(evaluation.contact_list()):
        closed = contacts is not None
        grasps.append(
            {
                "pose": evaluation.pose[i].tolist(),
                "contacts": contacts.tolist() if closed else None,
                "normals": evaluation.normals[i].tolist() if closed else None,
                "width": float(evaluation.width[i]),
                "collision_free": bool(evaluation.collision_free[i]),
                "quality": float(evaluation.quality[i]),
                "robust_quality": float(evaluation.robust_quality[i]),
                "valid": bool(evaluation.valid[i]),
            }
        )
    return {"grasps": grasps, "watertight": watertight}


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
    grasps = posed_grasp_views(outcome.grasps, outcome.pose, outcome.robust_quality)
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
    _knowledge_views(grasps, outcome)
    stats = {
        "attempted": outcome.attempted,
        "valid": outcome.valid,
        "faithful": outcome.faithful,
        "planned": int(np.sum(outcome.origin == PLANNED)),
        "collision_rejected": outcome.collision_rejected,
        "jaw_rejected": outcome.jaw_rejected,
        "timing_ms": outcome.timing_ms,
        **_category_stats(grasps),
        "rank_by": outcome.rank_by,
        "prior": outcome.prior,
        "pooled": outcome.pooled,
    }
    return {"parts": parts, "grasps": grasps, "stats": stats, "watertight": watertight}


def _knowledge_views(grasps: list[dict[str, Any]], outcome: TransferOutcome) -> None:
    """Add what each returned grasp's source knew: outcomes, predicted success, tags, category."""
    for i, g in enumerate(grasps):
        carried = g["origin"] != ORIGINS[PLANNED]
        trials, successes = int(outcome.source_trials[i]), int(outcome.source_successes[i])
        g["source_outcomes"] = {"trials": trials, "successes": successes} if carried else None
        g["predicted_success"] = float(outcome.predicted_success[i])
        g["tags"] = sorted(outcome.tags[i])
        g["source_category"] = outcome.source_category[i] if carried else None


def _category_stats(grasps: list[dict[str, Any]]) -> dict[str, Any]:
    """Returned carried-over grasps per source category ('' for none), and the first grasp's."""
    counts: dict[str, int] = {}
    for g in grasps:
        if g["origin"] != ORIGINS[PLANNED]:
            key = g["source_category"] or ""
            counts[key] = counts.get(key, 0) + 1
    best = grasps[0]["source_category"] if grasps and grasps[0]["origin"] != ORIGINS[PLANNED] else None
    return {"source_categories": counts, "best_source_category": best}
