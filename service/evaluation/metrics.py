"""The figures of one query and their summaries per method and set.

Words, as the report uses them. Of the `attempted` stored grasps carried onto a query, `valid` came
out as valid grasps on the query part. A valid grasp is `faithful` when it landed within
FAITHFUL_TURN_DEG / FAITHFUL_SHIFT_M of the stored grasp as mapped, `adapted` otherwise (seeded by the
stored grasp, re-aimed beyond the limits): valid = faithful + adapted. `planned` grasps were planned
on the query to top up parts with too few and are in neither count.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gtp.outcome import ADAPTED, PLANNED, TRANSFERRED, TransferOutcome
from gtp.similarity import primitive_kind

RETRIEVAL_KEYS = (
    "top1_category",
    "top3_category",
    "top1_kind",
    "top3_kind",
    "top1_category_or_kind",
    "top3_category_or_kind",
)
# Shares of same-category retrieval are meaningful only for queries whose category is stored.
CATEGORY_KEYS = ("top1_category", "top3_category")


@dataclass
class ObjectResult:
    """One object queried with one method; every figure the report prints for it."""

    name: str
    category: str | None
    subset: str | None
    method: str
    n_query_parts: int
    attempted: int
    valid: int
    faithful: int
    adapted: int
    n_planned: int
    n_returned: int
    p_valid: float
    faithful_of_attempted: float
    faithful_of_valid: float
    quality_all: float
    quality_all_faithful: float
    quality_valid: float
    quality_faithful: float
    quality_adapted: float
    quality_precomputed: float
    n_precomputed: int
    turn_deg_median: float | None  # of the valid grasps; None when there is none
    shift_mm_median: float | None
    query_ms: float
    direct_ms: float
    direct_n: int
    direct_quality: float
    category_in_database: bool
    retrieval: dict[str, float | None]
    faithful_qualities: list[float] = field(repr=False, default_factory=list)
    adapted_qualities: list[float] = field(repr=False, default_factory=list)
    precomputed_qualities: list[float] = field(repr=False, default_factory=list)


@dataclass(frozen=True)
class Query:
    """One object's query with one method, as measured by the protocol."""

    name: str
    category: str | None
    subset: str | None
    method: str
    outcome: TransferOutcome
    query_ms: float
    direct_ms: float
    direct_qualities: np.ndarray
    precomputed: list[float]
    category_in_database: bool


def _share(numerator: float, denominator: float) -> float:
    return float(numerator / denominator) if denominator else 0.0


def _mean(values: np.ndarray | list[float]) -> float:
    return float(np.mean(values)) if len(values) else 0.0


def _median(values: np.ndarray) -> float | None:
    return float(np.median(values)) if len(values) else None


def result_of(query: Query, categories: dict[int, str | None], kinds: dict[int, str]) -> ObjectResult:
    """The ObjectResult of one query; categories by stored object id, kinds by stored part id."""
    out = query.outcome
    quality = out.grasps.quality
    faithful_q = quality[out.origin == TRANSFERRED]
    adapted_q = quality[out.origin == ADAPTED]
    valid_mask = out.origin != PLANNED
    if len(faithful_q) != out.faithful or len(faithful_q) + len(adapted_q) != out.valid:
        raise RuntimeError(f"{query.name}: the returned grasps do not hold every valid transfer")
    query_kinds = [primitive_kind(p.superquadric) for p in out.segmentation.parts]
    return ObjectResult(
        name=query.name, category=query.category, subset=query.subset, method=query.method,
        n_query_parts=len(out.segmentation.parts), attempted=out.attempted, valid=out.valid,
        faithful=out.faithful, adapted=out.valid - out.faithful,
        n_planned=int((~valid_mask).sum()), n_returned=len(out.grasps),
        p_valid=_share(out.valid, out.attempted),
        faithful_of_attempted=_share(out.faithful, out.attempted),
        faithful_of_valid=_share(out.faithful, out.valid),
        quality_all=_share(float(faithful_q.sum() + adapted_q.sum()), out.attempted),
        quality_all_faithful=_share(float(faithful_q.sum()), out.attempted),
        quality_valid=_mean(quality[valid_mask]), quality_faithful=_mean(faithful_q),
        quality_adapted=_mean(adapted_q), quality_precomputed=_mean(query.precomputed),
        n_precomputed=len(query.precomputed),
        turn_deg_median=_median(out.turn_deg[valid_mask]),
        shift_mm_median=_median(out.shift_m[valid_mask] * 1e3),
        query_ms=query.query_ms, direct_ms=query.direct_ms, direct_n=len(query.direct_qualities),
        direct_quality=_mean(query.direct_qualities), category_in_database=query.category_in_database,
        retrieval=retrieval_rates(out, query.category, categories, kinds, query_kinds),
        faithful_qualities=faithful_q.tolist(), adapted_qualities=adapted_q.tolist(),
        precomputed_qualities=list(query.precomputed),
    )  # fmt: skip


def retrieval_rates(
    outcome: TransferOutcome,
    category: str | None,
    categories: dict[int, str | None],
    kinds: dict[int, str],
    query_kinds: list[str],
) -> dict[str, float | None]:
    """Shares of the query parts whose best match (top-1) or any of the best three (top-3) is of the
    same category, the same primitive kind, or either; None for a query with no ranked part."""
    hits = {key: 0 for key in RETRIEVAL_KEYS}
    n = 0
    for part_matches, kind in zip(outcome.matches, query_kinds, strict=True):
        if not part_matches:
            continue
        n += 1
        same_cat = [category is not None and categories.get(m.object_id) == category for m in part_matches]
        same_kind = [kinds.get(m.part_id) == kind for m in part_matches]
        either = [c or k for c, k in zip(same_cat, same_kind, strict=True)]
        for name, flags in (("category", same_cat), ("kind", same_kind), ("category_or_kind", either)):
            hits[f"top1_{name}"] += int(flags[0])
            hits[f"top3_{name}"] += int(any(flags[:3]))
    if n == 0:
        return {key: None for key in RETRIEVAL_KEYS}
    return {key: count / n for key, count in hits.items()}


def summarise(rows: list[ObjectResult]) -> dict[str, Any]:
    """Pooled figures of a group of results of one method.

    Counts and shares are pooled over grasps (sums of counts; quality means over every grasp of the
    group); retrieval is the mean over objects of their per-part shares, same-category retrieval over
    the objects whose category is stored only.
    """
    attempted = sum(r.attempted for r in rows)
    valid = sum(r.valid for r in rows)
    faithful = sum(r.faithful for r in rows)
    faithful_q = [q for r in rows for q in r.faithful_qualities]
    adapted_q = [q for r in rows for q in r.adapted_qualities]
    summary: dict[str, Any] = {
        "objects": len(rows),
        "attempted": attempted,
        "valid": valid,
        "faithful": faithful,
        "adapted": valid - faithful,
        "planned": sum(r.n_planned for r in rows),
        "p_valid": _share(valid, attempted),
        "p_valid_min": min((r.p_valid for r in rows), default=0.0),
        "faithful_of_attempted": _share(faithful, attempted),
        "faithful_of_valid": _share(faithful, valid),
        "quality_all": _share(sum(faithful_q) + sum(adapted_q), attempted),
        "quality_all_faithful": _share(sum(faithful_q), attempted),
        "quality_valid": _mean(faithful_q + adapted_q),
        "quality_faithful": _mean(faithful_q),
        "quality_adapted": _mean(adapted_q),
        "quality_precomputed": _mean([q for r in rows for q in r.precomputed_qualities]),
        "quality_direct": _mean([r.direct_quality for r in rows]),
        "query_ms_median": _median(np.array([r.query_ms for r in rows])),
        "direct_ms_median": _median(np.array([r.direct_ms for r in rows])),
        "objects_category_stored": sum(r.category_in_database for r in rows),
    }
    for key in RETRIEVAL_KEYS:
        pool = [r for r in rows if r.category_in_database] if key in CATEGORY_KEYS else rows
        values = [v for r in pool if (v := r.retrieval[key]) is not None]
        summary[key] = float(np.mean(values)) if values else None
    return summary


def summaries(results: list[ObjectResult], groups: dict[str, list[str]]) -> dict[str, dict[str, Any]]:
    """summarise() per group (a name and the object names in it) and method: {group: {method: ...}}."""
    methods = list(dict.fromkeys(r.method for r in results))
    out: dict[str, dict[str, Any]] = {}
    for group, names in groups.items():
        members = set(names)
        out[group] = {
            method: summarise([r for r in results if r.method == method and r.name in members])
            for method in methods
        }
    return out
