"""gtp's ranking of stored parts for a query part, after the study's volume-difference shortlist.

The shortlist (gtp.similarity.rank_parts, a Hamming scan of occupancy bits) is re-ordered by a
combined distance (volume difference + size, proportions and the D2 surface histogram), and the best
of it by how well each candidate's surface overlays the query part once aligned (gtp.registration).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gtp import tol
from gtp.budget import check_budget
from gtp.registration import PartAlignment, align_parts
from gtp.similarity import part_size, proportions, shape_distribution
from gtp.superquadric import Superquadric

# Weights of the size, proportion and surface terms beside the volume difference, chosen on the
# development meshes for top-1 retrieval (same category or primitive kind) and transfer validity.
SIZE_WEIGHT = 0.05
SURFACE_WEIGHT = 0.1
PROPORTION_WEIGHT = 0.05
# How many parts the Hamming scan shortlists per wanted match before re-ranking.
SHORTLIST_FACTOR = 4
# How many re-ranked candidates are aligned at least (every one of the top_k is aligned too), and
# the weight of the alignment residual (relative to the query part's size) beside the distance.
ALIGN_CANDIDATES = 6
ALIGNMENT_WEIGHT = 5.0
# Weight of the share of a candidate's grasps that would not fit the gripper once mapped onto the
# query part (a much larger or thinner stored part carries grasps the gripper cannot open to).
FIT_WEIGHT = 0.5


@dataclass(frozen=True)
class RankedPart:
    """One candidate kept for a query part.

    index     : its position in the candidate list
    score     : combined distance + alignment residual + FIT_WEIGHT x (1 - fit_share); lower is better
    alignment : the stored part laid onto the query part
    fit_share : share of its grasps whose opening, mapped through the alignment, fits the gripper
    """

    index: int
    score: float
    alignment: PartAlignment
    fit_share: float = 1.0


def fit_share(spans: np.ndarray, linear: np.ndarray, gripper_width: float) -> float:
    """Share of (g, 3) jaw spans (c2 - c1) whose length once mapped by (3, 3) linear fits the gripper."""
    if len(spans) == 0:
        return 1.0
    return float(np.mean(np.linalg.norm(spans @ linear.T, axis=1) <= gripper_width))


def combined_distance(
    volume_distance: np.ndarray,
    query: Superquadric,
    candidates: list[Superquadric],
    query_d2: np.ndarray,
    d2: np.ndarray,
) -> np.ndarray:
    """(c,) float gtp's part distance: volume difference + size, proportion and surface-shape terms.

    volume_distance : (c,) float the study's distance (occupancy Hamming fraction) to each candidate
    query, candidates : the query part's and the c candidates' superquadrics
    query_d2, d2    : (D2_BINS,) and (c, D2_BINS) float shape distributions of their surface samples
    """
    sizes = np.array([part_size(c) for c in candidates])
    size_term = np.abs(np.log(np.maximum(sizes, tol.TINY) / max(part_size(query), tol.TINY)))
    shape_term = np.abs(np.stack([proportions(c) for c in candidates]) - proportions(query)).sum(axis=1)
    surface_term = 0.5 * np.abs(d2 - query_d2[None, :]).sum(axis=1)
    return (
        volume_distance
        + SIZE_WEIGHT * size_term
        + PROPORTION_WEIGHT * shape_term
        + SURFACE_WEIGHT * surface_term
    )


def rank_by_alignment(
    target: Superquadric,
    target_points: np.ndarray,
    sources: list[tuple[Superquadric, np.ndarray]],
    distances: np.ndarray,
    top_k: int,
    spans: list[np.ndarray] | None = None,
    gripper_width: float = np.inf,
) -> list[RankedPart]:
    """The top_k sources by distance plus how well their surface overlays the query part once aligned.

    sources   : (superquadric, (n_s, 3) surface sample) of each candidate stored part, best first
    distances : (c,) float their similarity distances
    spans     : optional (g_i, 3) float jaw spans of each source's grasps, scored by fit_share
    Returns min(top_k, c) RankedParts, best first. The first max(ALIGN_CANDIDATES, top_k) sources are
    aligned and scored; the rest are never chosen, since at least top_k scored ones stand before them.
    """
    size = max(part_size(target), tol.TINY)
    scored = []
    for index, (sq, points) in enumerate(sources[: max(ALIGN_CANDIDATES, top_k)]):
        check_budget()
        alignment = align_parts(sq, points, target, target_points)
        fits = 1.0 if spans is None else fit_share(spans[index], alignment.linear, gripper_width)
        score = (
            float(distances[index]) + ALIGNMENT_WEIGHT * alignment.residual / size + FIT_WEIGHT * (1.0 - fits)
        )
        scored.append(RankedPart(index, score, alignment, fits))
    scored.sort(key=lambda item: (item.score, item.index))
    return scored[:top_k]


def rank_candidates(
    query: Superquadric,
    query_points: np.ndarray,
    candidates: list[tuple[Superquadric, np.ndarray]],
    volume_distance: np.ndarray,
    ids: np.ndarray,
    top_k: int,
    spans: list[np.ndarray] | None = None,
    gripper_width: float = np.inf,
    candidate_d2: np.ndarray | None = None,
) -> list[RankedPart]:
    """gtp's top_k of a shortlist, best first; RankedPart.index points into `candidates`.

    candidates      : (superquadric, (n_s, 3) surface sample) of each shortlisted stored part
    volume_distance : (c,) float the study's distance to each; ids: (c,) int their ids (tie-break)
    spans           : optional (g_i, 3) float jaw spans (c2 - c1) of each candidate's grasps
    candidate_d2    : optional (c, D2_BINS) float their shape distributions, computed when not given
    """
    if not candidates:
        return []
    if candidate_d2 is None:
        candidate_d2 = np.stack([shape_distribution(points) for _, points in candidates])
    combined = combined_distance(
        np.asarray(volume_distance, dtype=np.float64),
        query,
        [sq for sq, _ in candidates],
        shape_distribution(query_points),
        np.asarray(candidate_d2, dtype=np.float64),
    )
    order = np.lexsort((np.asarray(ids), combined))
    chosen = rank_by_alignment(
        query,
        query_points,
        [candidates[j] for j in order],
        combined[order],
        top_k,
        None if spans is None else [spans[j] for j in order],
        gripper_width,
    )
    return [RankedPart(int(order[r.index]), r.score, r.alignment, r.fit_share) for r in chosen]
