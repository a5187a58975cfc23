"""gtp's ranking of stored parts for a query part, after the study's volume-difference shortlist.

The shortlist (gtp.similarity.rank_parts, a Hamming scan of occupancy bits) is re-ordered by a
combined distance (volume difference + size, proportions and the D2 surface histogram), and the best
of it by how well each candidate's surface overlays the query part once aligned (gtp.registration).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gtp import tol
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


@dataclass(frozen=True)
class RankedPart:
    """One candidate kept for a query part: its position in the candidate list, score and alignment."""

    index: int
    score: float
    alignment: PartAlignment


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
) -> list[RankedPart]:
    """The top_k sources by distance plus how well their surface overlays the query part once aligned.

    sources   : (superquadric, (n_s, 3) surface sample) of each candidate stored part, best first
    distances : (c,) float their similarity distances
    Returns min(top_k, c) RankedParts, best first. The first max(ALIGN_CANDIDATES, top_k) sources are
    aligned and scored; the rest are never chosen, since at least top_k scored ones stand before them.
    """
    size = max(part_size(target), tol.TINY)
    scored = []
    for index, (sq, points) in enumerate(sources[: max(ALIGN_CANDIDATES, top_k)]):
        alignment = align_parts(sq, points, target, target_points)
        score = float(distances[index]) + ALIGNMENT_WEIGHT * alignment.residual / size
        scored.append(RankedPart(index, score, alignment))
    scored.sort(key=lambda item: (item.score, item.index))
    return scored[:top_k]


def rank_candidates(
    query: Superquadric,
    query_points: np.ndarray,
    candidates: list[tuple[Superquadric, np.ndarray]],
    volume_distance: np.ndarray,
    ids: np.ndarray,
    top_k: int,
) -> list[RankedPart]:
    """gtp's top_k of a shortlist, best first; RankedPart.index points into `candidates`.

    candidates      : (superquadric, (n_s, 3) surface sample) of each shortlisted stored part
    volume_distance : (c,) float the study's distance to each; ids: (c,) int their ids (tie-break)
    """
    if not candidates:
        return []
    combined = combined_distance(
        np.asarray(volume_distance, dtype=np.float64),
        query,
        [sq for sq, _ in candidates],
        shape_distribution(query_points),
        np.stack([shape_distribution(points) for _, points in candidates]),
    )
    order = np.lexsort((np.asarray(ids), combined))
    chosen = rank_by_alignment(query, query_points, [candidates[j] for j in order], combined[order], top_k)
    return [RankedPart(int(order[r.index]), r.score, r.alignment) for r in chosen]
