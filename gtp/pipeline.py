"""Grasps for a query mesh from the most similar parts of a part library: gtp's whole transfer method.

Read top to bottom: shortlist and rank library parts per query part, carry their grasps over, pose them
for the hand, top up parts that got too few with grasps planned on them, and choose what to return.
`transfer_onto` is the one entry point: the service calls it with its database as the library
(service.app.transfers), and a library user with an InMemoryLibrary (gtp.library) filled from meshes:

    library = InMemoryLibrary()
    library.add_mesh(mug, "mug")
    outcome = transfer_onto(QueryMesh.of(cup), library, TransferRequest(max_grasps=20))

Knowledge carried (gtp.knowledge): every returned grasp reports its source grasp's outcomes, a
predicted success (a success model's prior when the request gives one: prior_name 'learned', which
ranks a pool of carried and planned grasps: pool_carried; or robust quality on the query updated by the
source's outcomes weighted by fidelity), its tags and the source object's category (gtp.outcome).
Source parts tagged 'avoid' give no grasps, nor do source grasps tagged 'avoid'. With a `task`, only
grasps carrying that tag are returned and no planned top-up is made (planned grasps carry no tags), so
the answer can hold fewer grasps than asked for, or none.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Protocol

import numpy as np
import trimesh

from gtp import tol
from gtp.carry import Ranked, carry_over, plan_pool, pose_on_query, rigid_fit, spans, top_up
from gtp.defaults import DEFAULT_METHOD
from gtp.grasps import DEFAULT_MU
from gtp.gripper import Gripper, get_gripper
from gtp.knowledge import AVOID_TAG, fidelity_weight, predicted_success
from gtp.library import LibraryPart, PartLibrary, Shortlist
from gtp.outcome import TRANSFERRED, Match, Prior, TransferOutcome, TransferredGrasps
from gtp.poses import CollisionChecker
from gtp.ranking import SHORTLIST_FACTOR, rank_candidates
from gtp.rays import RayCaster
from gtp.segmentation import Part, Segmentation, segment_mesh
from gtp.similarity import occupancy_bits, part_size
from gtp.transfer import METHODS

# Every query part gets at least this many valid grasps, and an answer at least
# min(max_grasps, MIN_GRASPS_PER_RESPONSE): where transfer falls short, grasps planned on the part
# top it up (origin 'planned', never counted in attempted / valid).
MIN_GRASPS_PER_PART = 8
MIN_GRASPS_PER_RESPONSE = 20
# Stored grasps carried onto one query at most. Landing costs about 0.5 ms a grasp, and a query cut into
# many parts would otherwise carry parts x top_k x (grasps per stored part): 1,536 for an 8-part query
# against 64-grasp parts, to return 100. Below the cap every matched grasp is carried; above it each
# query part gets an equal share, split over its matches in rank order, each match giving its stored
# grasps best first (the order they were stored in: best robust quality first).
MAX_CARRIED = 600
# What orders the returned grasps (rank_by); quality breaks ties. Without rank_by: predicted_success
# when any grasp carried over (before the choice of what to return) has a source with outcomes, else
# quality (the v1 order).
RANK_BY = ("quality", "robust_quality", "predicted_success")
# With a learned success model ranking by predicted success (and no task), the answer is the best
# max_grasps of a pool, every grasp rated by the model alone: the transfer's POOL_CARRIED x max_grasps
# best (each query part's best min_grasps_per_part among them, top-ups included) and POOL_PLANNED grasps
# planned on the whole query (those whose contacts lie on one query part), as many whatever max_grasps,
# so that fewer asked for is the start of more asked for. The sources' outcomes count through the
# model, which learnt from them, and not once more per grasp: bench_knowledge measured this pool's
# top-20s ahead of planning by robust quality on the catalog and on held-out meshes, where counting
# each source's own outcomes as well was not (bench/README.md).
POOL_CARRIED = 5
POOL_PLANNED = 2 * MIN_GRASPS_PER_RESPONSE


@dataclass(frozen=True)
class TransferRequest:
    """What a transfer is asked: every setting of transfer_onto in one value.

    top_k           : library parts matched per query part
    max_grasps      : grasps returned at most
    gripper         : the hand the grasps are posed for (default preset)
    exclude_object_ids : library objects whose parts are never matched
    method          : 'gtp' (re-ranked and aligned) or 'paper' (the study's), gtp.defaults.METHODS
    seed            : seed of every random step; None for 0
    rank_by         : one of RANK_BY, or None for predicted_success once sources have outcomes, else quality
    task            : keep only grasps carrying this tag, and plan no top-up (module docstring)
    prior           : the prior mean of predicted_success for every grasp, or a function of the posed
                      grasps giving each one's, or None for each grasp's robust quality
    prior_name      : what the prior is: 'learned' for a success model's (the answer is then pooled when
                      ranked by predicted success), None for 'given' (or 'robust_quality' without prior)
    source_weight   : in [0, 1], how much the sources' outcomes count in predicted_success (0: not at
                      all); None for 0 when the learned model rates the grasps (it learnt from those
                      outcomes), else 1
    support_plane   : (a, b, c, d), the plane the query stands on (a*x + b*y + c*z + d = 0, the normal
                      towards the object): no link of the hand may cross it; None for none
    and the method's budgets, whose defaults are the module constants of the same names.
    """

    top_k: int = 3
    max_grasps: int = 100
    gripper: Gripper = field(default_factory=get_gripper)
    mu: float = DEFAULT_MU
    exclude_object_ids: frozenset[int] = frozenset()
    method: str = DEFAULT_METHOD
    seed: int | None = None
    min_grasps_per_part: int = MIN_GRASPS_PER_PART
    rank_by: str | None = None
    task: str | None = None
    prior: Prior = None
    prior_name: str | None = None
    source_weight: float | None = None
    support_plane: tuple[float, float, float, float] | None = None
    min_grasps_per_response: int = MIN_GRASPS_PER_RESPONSE
    max_carried: int = MAX_CARRIED
    pool_carried: int = POOL_CARRIED
    pool_planned: int = POOL_PLANNED

    def __post_init__(self) -> None:
        excluded: Iterable[int] = self.exclude_object_ids
        object.__setattr__(self, "exclude_object_ids", frozenset(int(i) for i in excluded))

    def problem(self) -> str | None:
        """A sentence saying what to change when the request names an unknown method or order."""
        if self.method not in METHODS:
            return f"method {self.method!r} is not known; use one of {', '.join(METHODS)}"
        if self.rank_by is not None and self.rank_by not in RANK_BY:
            return f"rank_by {self.rank_by!r} is not known; use one of {', '.join(RANK_BY)}"
        return None


class Query(Protocol):
    """A query mesh ready for transfer: its segmentation, ray caster and collision checker."""

    @property
    def mesh(self) -> trimesh.Trimesh: ...
    @property
    def segmentation(self) -> Segmentation: ...
    @property
    def caster(self) -> RayCaster: ...
    @property
    def checker(self) -> CollisionChecker: ...


@dataclass(frozen=True)
class QueryMesh:
    """A Query built here at once (the service keeps prepared queries in a cache instead)."""

    mesh: trimesh.Trimesh
    segmentation: Segmentation
    caster: RayCaster
    checker: CollisionChecker

    @classmethod
    def of(cls, mesh: trimesh.Trimesh, seed: int = 0) -> QueryMesh:
        return cls(mesh, segment_mesh(mesh, seed=seed), RayCaster(mesh), CollisionChecker(mesh))


class _Clock:
    """Milliseconds per named stage, measured back to back."""

    def __init__(self) -> None:
        self.start = self.last = time.perf_counter()
        self.ms: dict[str, float] = {}

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.ms[stage] = (now - self.last) * 1e3
        self.last = now

    def total(self) -> dict[str, float]:
        return {**self.ms, "total": (time.perf_counter() - self.start) * 1e3}


def transfer_onto(query: Query, library: PartLibrary, request: TransferRequest) -> TransferOutcome:
    """Grasps for the query from the library parts most similar to each of its parts, posed for the hand.

    Every landed grasp is given a collision-free pose for the request's gripper (whatever gripper the
    library's grasps were planned for) and kept only if one exists and the jaws land on it. A query part
    left with fewer than min_grasps_per_part (nothing matched, or too few landed) is topped up with robot
    grasps planned directly on it, as is the answer when it would hold fewer than
    min(max_grasps, min_grasps_per_response); planned grasps count in neither attempted nor valid.
    A request with an unknown method or rank_by is a ValueError (TransferRequest.problem).
    """
    problem = request.problem()
    if problem is not None:
        raise ValueError(problem)
    clock = _Clock()
    hand, seed = request.gripper, 0 if request.seed is None else request.seed
    if request.support_plane is not None:
        plane = np.asarray(request.support_plane, dtype=np.float64)
        query = QueryMesh(query.mesh, query.segmentation, query.caster, query.checker.with_plane(plane))
    segmentation = query.segmentation
    ranked, stored = _match_parts(segmentation, library, request)
    matches = [
        [_match_of(part, r, stored[r.part_id]) for r in rs]
        for part, rs in zip(segmentation.parts, ranked, strict=True)
    ]
    clock.lap("match")
    landed, attempted = carry_over(
        query.mesh, query.caster, segmentation, ranked, stored, gripper_width=hand.max_opening,
        mu=request.mu, method=request.method, max_carried=request.max_carried,
    )  # fmt: skip
    clock.lap("transfer")
    rng = np.random.default_rng(seed)
    carried, rejected = pose_on_query(query.caster, query.checker, hand, landed, request.mu, rng)
    clock.lap("pose")
    planned, wide, rank_by, prior_name = _plan(query, carried, request, seed)
    clock.lap("plan")
    weight = request.source_weight
    weight = (0.0 if prior_name == "learned" else 1.0) if weight is None else weight
    found = _choose(carried, planned, wide, rank_by, request, weight)
    return TransferOutcome(
        **{f.name: getattr(found, f.name) for f in fields(TransferredGrasps)},
        segmentation=segmentation, matches=matches, attempted=attempted, valid=len(carried.grasps),
        faithful=int(np.sum(carried.origin == TRANSFERRED)), collision_rejected=rejected[0],
        jaw_rejected=rejected[1], timing_ms=clock.total(), rank_by=rank_by, prior=prior_name,
        pooled=wide is not None, warnings=_task_warnings(found, landed, carried, request),
    )  # fmt: skip


def _match_parts(
    segmentation: Segmentation, library: PartLibrary, request: TransferRequest
) -> tuple[list[list[Ranked]], Mapping[int, LibraryPart]]:
    """Per query part its top_k library parts, and the library parts shortlisted (by id; a part the
    library no longer holds is absent). gtp's ranking re-orders a shortlist SHORTLIST_FACTOR times
    longer than the top_k it keeps."""
    top_k, method = request.top_k, request.method
    length = top_k * SHORTLIST_FACTOR if method == "gtp" else top_k
    descriptors = [occupancy_bits(part.superquadric) for part in segmentation.parts]
    shortlists = library.shortlist(descriptors, length, request.exclude_object_ids)
    stored = library.parts({i for s in shortlists for i, _ in s})
    return _rank(segmentation, shortlists, stored, top_k, method, request.gripper.max_opening), stored


def _plan(
    query: Query, carried: TransferredGrasps, request: TransferRequest, seed: int
) -> tuple[TransferredGrasps, TransferredGrasps | None, str, str]:
    """The top-up (none for a task), the pool's planned grasps (None unless pooled), the order and the
    prior's name."""
    mesh, caster, checker, segmentation = query.mesh, query.caster, query.checker, query.segmentation
    hand, mu, task = request.gripper, request.mu, request.task
    # The top-up does not depend on max_grasps, so fewer asked for is a subset of more asked for.
    planned = TransferredGrasps.concatenate([]) if task is not None else top_up(
        mesh, caster, checker, segmentation, carried, request.min_grasps_per_part,
        request.min_grasps_per_response, hand, mu, seed,
    )  # fmt: skip
    prior_name = _prior_name(request)
    rank_by = _rank_by(request.rank_by, carried)
    pooled = prior_name == "learned" and rank_by == "predicted_success" and task is None
    wide = None
    if pooled:
        wide = plan_pool(mesh, caster, checker, segmentation, hand, mu, seed, request.pool_planned)
    return planned, wide, rank_by, prior_name


def _prior_name(request: TransferRequest) -> str:
    """'robust_quality' without a prior, else the request's name for it ('given' when it has none)."""
    if request.prior is None:
        return "robust_quality"
    return "given" if request.prior_name is None else request.prior_name


def _task_warnings(
    found: TransferredGrasps,
    landed: TransferredGrasps,
    carried: TransferredGrasps,
    request: TransferRequest,
) -> tuple[str, ...]:
    """Why a task's answer holds fewer than the min(max_grasps, min_grasps_per_response) grasps an answer
    without one holds: none is planned for a task, so only carried grasps carrying its tag count, and
    those may not match, land or find a collision-free pose for the hand."""
    task, hand = request.task, request.gripper
    wanted = min(request.max_grasps, request.min_grasps_per_response)
    if task is None or len(found.grasps) >= wanted:
        return ()

    def tagged(grasps: TransferredGrasps) -> int:
        return sum(1 for t in grasps.tags if task in t)

    said = (
        f"task {task!r}: {len(found.grasps)} grasps, fewer than the {wanted} of an answer without a task: "
        f"only grasps carried from stored parts or grasps tagged {task!r} are returned, and none is "
        f"planned; {tagged(landed)} such grasps landed on this mesh and {tagged(carried)} of them have a "
        f"collision-free pose for {hand.name}"
    )
    if tagged(landed) == 0:
        said += f" (nothing stored tagged {task!r} matched a part of this mesh: raise top_k or tag more)"
    elif tagged(carried) < tagged(landed):
        said += " (another gripper, or the same request without the task, may hold more)"
    return (said,)


def _rank_by(rank_by: str | None, carried: TransferredGrasps) -> str:
    """rank_by, or when None predicted_success if any carried grasp's source has outcomes, else quality."""
    if rank_by is not None:
        return rank_by
    return "predicted_success" if bool(np.any(carried.source_trials > 0)) else "quality"


def _choose(
    carried: TransferredGrasps,
    planned: TransferredGrasps,
    wide: TransferredGrasps | None,
    rank_by: str,
    request: TransferRequest,
    source_weight: float,
) -> TransferredGrasps:
    """The grasps to return, with their predicted success, best first by rank_by. A task keeps only the
    grasps carrying its tag. With `wide` (the pool's pool_planned grasps), the best max_grasps by
    predicted success of those and the carried and top-up grasps' best pool_carried x max_grasps."""
    task, max_grasps, prior = request.task, request.max_grasps, request.prior
    per_part = request.min_grasps_per_part
    found = _with_prediction(TransferredGrasps.concatenate([carried, planned]), prior, source_weight)
    if task is not None:
        found = found.take(np.array([task in t for t in found.tags], dtype=bool))
    if wide is None:
        return _select(found, max_grasps, per_part, _score(found, rank_by))
    best = _select(found, request.pool_carried * max_grasps, per_part, _score(found, rank_by))
    pool = TransferredGrasps.concatenate([best, _with_prediction(wide, prior, source_weight)])
    return _select(pool, max_grasps, 0, pool.predicted_success)


def _with_prediction(
    found: TransferredGrasps, prior: Prior = None, source_weight: float = 1.0
) -> TransferredGrasps:
    """The posed grasps with their predicted success (gtp.knowledge): 'adapted' and planned grasps get
    fidelity weight 0, so their prediction rests on their prior (robust quality on the query) alone."""
    weight = source_weight * fidelity_weight(found.turn_deg, found.shift_m, found.origin == TRANSFERRED)
    mean = prior(found) if callable(prior) else prior
    predicted = predicted_success(
        found.robust_quality, found.source_trials, found.source_successes, weight, mean
    )
    return replace(found, predicted_success=predicted)


def _score(found: TransferredGrasps, rank_by: str) -> np.ndarray:
    """(k,) float the grasps are ordered by (quality breaks ties)."""
    if rank_by == "robust_quality":
        return found.robust_quality
    if rank_by == "predicted_success":
        return found.predicted_success
    return found.grasps.quality


def _rank(
    segmentation: Segmentation,
    shortlists: list[Shortlist],
    stored: Mapping[int, LibraryPart],
    top_k: int,
    method: str,
    gripper_width: float,
) -> list[list[Ranked]]:
    """Per query part, its top_k stored parts: the shortlist's order ('paper') or gtp's re-rank."""
    ranked = []
    for part, shortlist in zip(segmentation.parts, shortlists, strict=True):
        present = [(i, d) for i, d in shortlist if i in stored]
        if method != "gtp":
            ranked.append([Ranked(i, d, None, rigid_fit(stored[i], gripper_width)) for i, d in present])
            continue
        chosen = rank_candidates(
            part.superquadric,
            part.points,
            [(stored[i].superquadric, stored[i].points) for i, _ in present],
            np.array([d for _, d in present]),
            np.array([i for i, _ in present], dtype=np.int64),
            top_k,
            [spans(stored[i].grasps) for i, _ in present],
            gripper_width,
            candidate_d2=np.stack([stored[i].d2 for i, _ in present]) if present else None,
        )
        ranked.append([Ranked(present[r.index][0], r.score, r.alignment, r.fit_share) for r in chosen])
    return ranked


def _match_of(part: Part, ranked: Ranked, source: LibraryPart) -> Match:
    ratio = part_size(source.superquadric) / max(part_size(part.superquadric), tol.TINY)
    return Match(
        ranked.part_id, source.object_id, source.object_name, ranked.distance, ratio, ranked.fit_share,
        AVOID_TAG in source.tags,
    )  # fmt: skip


def _select(found: TransferredGrasps, max_grasps: int, per_part: int, score: np.ndarray) -> TransferredGrasps:
    """At most max_grasps of the found grasps, best (k,) score first (quality breaks ties), keeping each
    part's best per_part."""
    order = np.lexsort((-found.grasps.quality, -score))
    rank_in_part = np.zeros(len(order), dtype=np.int64)
    seen: dict[int, int] = {}
    for position, row in enumerate(order):
        part = int(found.query_part[row])
        rank_in_part[position] = seen.get(part, 0)
        seen[part] = rank_in_part[position] + 1
    reserved = rank_in_part < per_part
    # Reserved rows first (each part's best), then the rest; the response is then ordered by score.
    chosen = np.concatenate([order[reserved], order[~reserved]])[:max_grasps]
    return found.take(chosen[np.lexsort((-found.grasps.quality[chosen], -score[chosen]))])
