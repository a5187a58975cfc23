"""The transfer use-case: grasps for a new mesh from the stored parts most similar to its parts.

Read top to bottom: segment the query, shortlist and rank stored parts per query part, carry their
grasps over, top up parts that got too few with grasps planned on them, and choose what to return.
`gtp eval` calls `transfer_mesh` on the same code path as POST /transfer.

Knowledge carried (gtp.knowledge): every returned grasp reports its source grasp's outcomes, a
predicted success (the success model the stored trials teach, GTP_PRIOR=learned, which ranks a pool
of carried and planned grasps: POOL_CARRIED; or, until there is one, robust quality on the query
updated by the source's outcomes weighted by fidelity),
its tags (source grasp's and source part's for 'transferred' grasps; the source part's only for
'adapted' ones, which landed too far from their source grasp for its tags to hold; none when planned)
and the source object's category. Source parts tagged 'avoid' give no grasps, nor do source grasps
tagged 'avoid'. With a `task`, only grasps carrying that tag are returned and no planned top-up is made
(planned grasps carry no tags), so the response can hold fewer grasps than asked for, or none.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, fields, replace

import numpy as np
import trimesh
from sqlalchemy.orm import Session

from gtp import tol
from gtp.defaults import DEFAULT_METHOD
from gtp.grasps import DEFAULT_MU, Grasps, assign_grasps
from gtp.gripper import Gripper
from gtp.knowledge import AVOID_TAG, SuccessModel, fidelity_weight, predicted_success
from gtp.poses import CollisionChecker
from gtp.ranking import SHORTLIST_FACTOR, fit_share, rank_candidates
from gtp.rays import RayCaster
from gtp.registration import PartAlignment
from gtp.robot_grasps import RobotGrasps, plan_robot_grasps, pose_contacts
from gtp.robust import robust_quality
from gtp.segmentation import Part, Segmentation
from gtp.similarity import occupancy_bits, part_size, rank_parts
from gtp.transfer import METHODS, TransferResult, transfer_grasps
from service.errors import InvalidInput
from service.grippers import resolve_gripper
from service.mesh_cache import Prepared
from service.store import repositories
from service.store.repositories import SourcePart
from service.success_model import query_prior
from service.usecases import Service

# Every query part gets at least this many valid grasps, and a response at least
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
# Origins of a returned grasp: carried over faithfully from a stored grasp; seeded by a stored grasp
# but landed beyond the fidelity limits (gtp.transfer.is_faithful); planned on the query itself.
ORIGINS = ("transferred", "adapted", "planned")
TRANSFERRED, ADAPTED, PLANNED = range(3)
# A match says so when the stored part is more than SIZE_MISMATCH times larger or smaller than the
# query part, or fewer than POOR_FIT of its grasps fit the gripper once mapped onto it.
SIZE_MISMATCH = 2.0
POOR_FIT = 0.5
# What orders the returned grasps (form field rank_by); quality breaks ties. Without rank_by:
# predicted_success when any grasp carried over (before the choice of what to return) has a source
# with outcomes, else quality (the v1 order).
RANK_BY = ("quality", "robust_quality", "predicted_success")
# With the learned success model ranking by predicted success (and no task), the answer is the best
# max_grasps of a pool, every grasp rated by the model alone: the transfer's POOL_CARRIED x max_grasps
# best (each query part's best min_grasps_per_part among them, top-ups included) and POOL_PLANNED grasps
# planned on the whole query (those whose contacts lie on one query part), as many whatever max_grasps,
# so that fewer asked for is the start of more asked for. The sources' outcomes count through the
# model, which learnt from them, and not once more per grasp: bench_knowledge measured this pool's
# top-20s ahead of planning by robust quality on the catalog and on held-out meshes, where counting
# each source's own outcomes as well was not (bench/README.md).
POOL_CARRIED = 5
POOL_PLANNED = 2 * MIN_GRASPS_PER_RESPONSE
_POOL_SEED = 2  # the pool's planning draws from default_rng([seed, _POOL_SEED]), apart from the top-up


@dataclass(frozen=True)
class Match:
    """A stored part ranked for a query part.

    distance: 0 for the same normalised solid; the study's volume difference (in [0, 1]) for method
    'paper', gtp's combined distance (volume difference + size and surface-shape terms + alignment
    residual relative to the query part's size) for 'gtp'.
    """

    part_id: int
    object_id: int
    object_name: str
    distance: float
    size_ratio: float
    fit_share: float
    avoided: bool = False

    @property
    def note(self) -> str | None:
        """A sentence when the stored part is a poor fit for the query part or the gripper, or avoided."""
        notes = ["the stored part is tagged 'avoid': it gives no grasps"] if self.avoided else []
        if self.size_ratio > SIZE_MISMATCH or self.size_ratio < 1.0 / SIZE_MISMATCH:
            notes.append(f"the stored part is {self.size_ratio:.2g} times the query part's size")
        if self.fit_share < POOR_FIT:
            notes.append(
                f"only {self.fit_share:.0%} of its grasps fit the gripper once mapped onto the query part"
            )
        return "; ".join(notes) or None


@dataclass(frozen=True)
class TransferredGrasps:
    """k grasps for a query with where each came from and what is known of its source.

    grasps          : k grasps on the query
    query_part      : (k,) int query part index of each grasp (both contacts lie on its faces)
    origin          : (k,) int index into ORIGINS
    source_part_id  : (k,) int stored part id, -1 for planned grasps
    source_grasp_id : (k,) int stored grasp id, -1 for planned grasps
    turn_deg, shift_m : (k,) float fidelity against the source grasp as mapped, NaN for planned grasps
    pose            : (k, 4, 4) float collision-free mesh_from_gripper pose of each grasp for the gripper
    robust_quality  : (k,) float in [0, 1]
    source_trials, source_successes : (k,) int outcomes of each grasp's source (0 for planned grasps)
    tags            : (k,) object, a frozenset of tags per grasp; source_category : (k,) object, str or None
    predicted_success : (k,) float in [0, 1] (gtp.knowledge.predicted_success)
    While a transfer runs, pose, robust_quality and predicted_success are NaN until the grasps are posed
    on the query and predicted.
    """

    grasps: Grasps
    query_part: np.ndarray
    origin: np.ndarray
    source_part_id: np.ndarray
    source_grasp_id: np.ndarray
    turn_deg: np.ndarray
    shift_m: np.ndarray
    pose: np.ndarray
    robust_quality: np.ndarray
    source_trials: np.ndarray
    source_successes: np.ndarray
    tags: np.ndarray
    source_category: np.ndarray
    predicted_success: np.ndarray

    @classmethod
    def planned(cls, robot: RobotGrasps, part: int | np.ndarray) -> TransferredGrasps:
        """Planned grasps on a query part, or (k,) int one part per grasp."""
        k = len(robot)
        none = np.full(k, -1, dtype=np.int64)
        nan = np.full(k, np.nan)
        zero = np.zeros(k, dtype=np.int64)
        return cls(
            robot.grasps, np.broadcast_to(np.asarray(part, dtype=np.int64), (k,)).copy(),
            np.full(k, PLANNED), none, none, nan, nan, robot.pose,
            robot.robust_quality, zero, zero, _objects(k, frozenset()), _objects(k, None), nan,
        )  # fmt: skip

    @classmethod
    def concatenate(cls, items: list[TransferredGrasps]) -> TransferredGrasps:
        if not items:
            return cls.planned(RobotGrasps(Grasps.empty(), np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0)), 0)
        return cls(
            Grasps.concatenate([f.grasps for f in items]),
            *(np.concatenate([getattr(f, name) for f in items]) for name in _PER_GRASP_ARRAYS),
        )

    def take(self, index: np.ndarray) -> TransferredGrasps:
        arrays = (getattr(self, name)[index] for name in _PER_GRASP_ARRAYS)
        return TransferredGrasps(self.grasps.take(index), *arrays)


_PER_GRASP_ARRAYS = (
    "query_part", "origin", "source_part_id", "source_grasp_id", "turn_deg", "shift_m", "pose",
    "robust_quality", "source_trials", "source_successes", "tags", "source_category", "predicted_success",
)  # fmt: skip


# The prior mean of predicted success (transfer_mesh's `prior`): one value for every grasp, a function of
# the posed grasps giving each one's (for example a gtp.knowledge.SuccessModel of their features), or None
# for each grasp's robust quality on the query.
Prior = float | Callable[[TransferredGrasps], np.ndarray] | None


@dataclass(frozen=True, kw_only=True)
class TransferOutcome(TransferredGrasps):
    """Grasps for a query mesh, carried over from stored parts or planned where transfer fell short.

    The grasps (TransferredGrasps) are the valid ones, best first by rank_by (each part's best
    MIN_GRASPS_PER_PART kept), and:
    segmentation    : the query's parts
    matches         : per query part, its ranked stored parts
    rank_by         : what ordered the grasps
    prior           : the prior mean of predicted success: 'learned' (service.success_model),
                      'robust_quality' or 'given' (transfer_mesh's prior)
    pooled          : whether grasps planned on the whole query competed with the carried ones, all
                      rated by the learned model (POOL_CARRIED); then no part keeps a reserved share
    attempted       : stored grasps carried over; valid: those that came out valid with a collision-free
                      pose whose jaws land on them; faithful: those valid within the fidelity limits
    collision_rejected : landed grasps with no collision-free pose on the query; jaw_rejected: those
                      whose jaws, closed along the free pose, meet other material first
    warnings        : sentences for the user: a task that left the answer short, and why
    """

    segmentation: Segmentation
    matches: list[list[Match]]
    attempted: int
    valid: int
    faithful: int
    collision_rejected: int
    jaw_rejected: int
    timing_ms: dict[str, float] = field(default_factory=dict)
    rank_by: str = "quality"
    prior: str = "robust_quality"
    pooled: bool = False
    warnings: tuple[str, ...] = ()

    @property
    def transferred(self) -> np.ndarray:
        """(k,) bool carried over from a stored grasp (faithfully or not)."""
        return self.origin != PLANNED


@dataclass(frozen=True)
class _Ranked:
    part_id: int
    distance: float
    alignment: PartAlignment | None
    fit_share: float


def _objects(k: int, value: object) -> np.ndarray:
    """(k,) object array holding value in every row."""
    out = np.empty(k, dtype=object)
    for i in range(k):
        out[i] = value
    return out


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


def transfer_mesh(
    service: Service,
    mesh: trimesh.Trimesh,
    *,
    top_k: int = 3,
    max_grasps: int = 100,
    gripper: Gripper | str | None = None,
    gripper_width: float | None = None,
    mu: float = DEFAULT_MU,
    exclude_object_ids: Iterable[int] = (),
    method: str = DEFAULT_METHOD,
    seed: int | None = None,
    min_grasps_per_part: int = MIN_GRASPS_PER_PART,
    rank_by: str | None = None,
    task: str | None = None,
    prior: Prior = None,
    source_weight: float | None = None,
    support_plane: np.ndarray | None = None,
) -> TransferOutcome:
    """Grasps for the mesh from the stored parts most similar to each of its parts, posed for the gripper.

    Every landed grasp is given a collision-free pose for the query's gripper (whatever gripper the
    stored grasps were planned for) and kept only if one exists and the jaws land on it. A query part
    left with fewer than min_grasps_per_part (nothing matched, or too few landed) is topped up with robot
    grasps planned directly on it, as is the response when it would hold fewer than
    min(max_grasps, MIN_GRASPS_PER_RESPONSE); planned grasps count in neither attempted nor valid.
    gripper: Gripper, preset name or JSON text (default robotiq-2f85); gripper_width overrides its opening.
    rank_by: one of RANK_BY, or None for predicted_success once sources have outcomes, else quality.
    task: keep only grasps carrying this tag, and plan no top-up (module docstring).
    prior: the prior mean of predicted_success for every grasp, or a function of the posed grasps
    giving each one's, or None for each grasp's robust quality.
    source_weight: in [0, 1], how much the sources' outcomes count in predicted_success (0: not at all);
    None for 0 when the learned model rates the grasps (it learnt from those outcomes), else 1.
    support_plane: (4,) [a, b, c, d], the plane the query stands on; no hand may cross it.
    With the learned model and rank_by predicted_success, the answer is pooled (POOL_CARRIED).
    """
    if method not in METHODS:
        raise InvalidInput(f"method {method!r} is not known; use one of {', '.join(METHODS)}")
    if rank_by is not None and rank_by not in RANK_BY:
        raise InvalidInput(f"rank_by {rank_by!r} is not known; use one of {', '.join(RANK_BY)}")
    hand = resolve_gripper(gripper, gripper_width)
    seed = service.settings.seed if seed is None else seed
    clock = _Clock()
    prepared = service.meshes.prepare(mesh, seed)
    segmentation = prepared.segmentation
    clock.lap("segment")
    excluded = {int(i) for i in exclude_object_ids}
    shortlists, stored, model = _read_sources(service, segmentation, top_k, method, excluded, prior is None)
    ranked = _rank(segmentation, shortlists, stored, top_k, method, hand.max_opening)
    matches = [
        [_match_of(part, r, stored[r.part_id]) for r in rs]
        for part, rs in zip(segmentation.parts, ranked, strict=True)
    ]
    clock.lap("match")
    # The query's ray caster and collision checker, shared by every transfer and plan below.
    caster, checker = prepared.caster, prepared.checker
    if support_plane is not None:
        checker = checker.with_plane(support_plane)
    landed, attempted = _carry_over(
        mesh, caster, segmentation, ranked, stored, gripper_width=hand.max_opening, mu=mu, method=method
    )
    clock.lap("transfer")
    carried, rejected = _pose_on_query(caster, checker, hand, landed, mu, np.random.default_rng(seed))
    clock.lap("pose")
    # The top-up does not depend on max_grasps, so fewer asked for is a subset of more asked for.
    planned = TransferredGrasps.concatenate([]) if task is not None else _top_up(
        mesh, caster, checker, segmentation, carried, min_grasps_per_part, MIN_GRASPS_PER_RESPONSE,
        hand, mu, seed,
    )  # fmt: skip
    prior, prior_name = _prior(prior, model, prepared, hand)
    rank_by = _rank_by(rank_by, carried)
    pooled = prior_name == "learned" and rank_by == "predicted_success" and task is None
    wide = _plan_pool(mesh, caster, checker, segmentation, hand, mu, seed) if pooled else None
    clock.lap("plan")
    weight = (0.0 if prior_name == "learned" else 1.0) if source_weight is None else source_weight
    found = _choose(carried, planned, wide, rank_by, task, max_grasps, min_grasps_per_part, prior, weight)
    return TransferOutcome(
        **{f.name: getattr(found, f.name) for f in fields(TransferredGrasps)},
        segmentation=segmentation, matches=matches, attempted=attempted, valid=len(carried.grasps),
        faithful=int(np.sum(carried.origin == TRANSFERRED)), collision_rejected=rejected[0],
        jaw_rejected=rejected[1], timing_ms=clock.total(), rank_by=rank_by, prior=prior_name,
        pooled=pooled, warnings=_task_warnings(task, found, landed, carried, max_grasps, hand),
    )  # fmt: skip


def _task_warnings(
    task: str | None,
    found: TransferredGrasps,
    landed: TransferredGrasps,
    carried: TransferredGrasps,
    max_grasps: int,
    hand: Gripper,
) -> tuple[str, ...]:
    """Why a task's answer holds fewer than the min(max_grasps, MIN_GRASPS_PER_RESPONSE) grasps an answer
    without one holds: none is planned for a task, so only carried grasps carrying its tag count, and
    those may not match, land or find a collision-free pose for the hand."""
    wanted = min(max_grasps, MIN_GRASPS_PER_RESPONSE)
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


def _read_sources(
    service: Service, segmentation: Segmentation, top_k: int, method: str, excluded: set[int], learn: bool
) -> tuple[list[list[tuple[int, float]]], dict[int, SourcePart], SuccessModel | None]:
    """Per query part its shortlist (_shortlist), the stored parts shortlisted (a part deleted since the
    shortlist is absent) and, when `learn`, the success model of the objects not excluded."""
    with service.db.read() as session:
        shortlists = _shortlist(service, session, segmentation, top_k, method, excluded)
        wanted = {i for s in shortlists for i, _ in s}
        stored = repositories.source_parts(session, wanted)
        model = _learned_model(service, session, excluded) if learn else None
    # Parts deleted through another replica since the index last grew drop out of it now.
    service.index.forget(wanted - set(stored))
    return shortlists, stored, model


def _learned_model(service: Service, session: Session, excluded: set[int]) -> SuccessModel | None:
    """With GTP_PRIOR=learned, the success model of the stored trials of the objects not excluded (None
    until there is one, and with GTP_PRIOR=robust_quality)."""
    return service.models.model(session, excluded) if service.settings.prior == "learned" else None


def _prior(prior: Prior, model: SuccessModel | None, prepared: Prepared, hand: Gripper) -> tuple[Prior, str]:
    """The prior of predicted success and its name: the caller's, else the learned model's on the
    query, else None (robust quality)."""
    if prior is not None:
        return prior, "given"
    if model is not None:
        return query_prior(model, prepared.body, hand), "learned"
    return None, "robust_quality"


def _rank_by(rank_by: str | None, carried: TransferredGrasps) -> str:
    """rank_by, or when None predicted_success if any carried grasp's source has outcomes, else quality."""
    if rank_by is not None:
        return rank_by
    return "predicted_success" if bool(np.any(carried.source_trials > 0)) else "quality"


def _plan_pool(
    mesh: trimesh.Trimesh,
    caster: RayCaster,
    checker: CollisionChecker,
    segmentation: Segmentation,
    gripper: Gripper,
    mu: float,
    seed: int,
) -> TransferredGrasps:
    """The pool's planned grasps: POOL_PLANNED robot grasps planned on the whole query (seeded apart
    from the top-up), those whose contacts lie on one query part, each assigned to it."""
    rng = np.random.default_rng([seed, _POOL_SEED])
    result = plan_robot_grasps(mesh, POOL_PLANNED, gripper, mu, rng=rng, caster=caster, checker=checker)
    part = assign_grasps(result.grasps.grasps, segmentation.face_labels)
    return TransferredGrasps.planned(result.grasps.take(part >= 0), part[part >= 0])


def _choose(
    carried: TransferredGrasps,
    planned: TransferredGrasps,
    wide: TransferredGrasps | None,
    rank_by: str,
    task: str | None,
    max_grasps: int,
    per_part: int,
    prior: Prior,
    source_weight: float,
) -> TransferredGrasps:
    """The grasps to return, with their predicted success, best first by rank_by. A task keeps only the
    grasps carrying its tag. With `wide` (the pool's POOL_PLANNED grasps), the best max_grasps by
    predicted success of those and the carried and top-up grasps' best POOL_CARRIED x max_grasps."""
    found = _with_prediction(TransferredGrasps.concatenate([carried, planned]), prior, source_weight)
    if task is not None:
        found = found.take(np.array([task in t for t in found.tags], dtype=bool))
    if wide is None:
        return _select(found, max_grasps, per_part, _score(found, rank_by))
    best = _select(found, POOL_CARRIED * max_grasps, per_part, _score(found, rank_by))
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


def _pose_on_query(
    caster: RayCaster,
    checker: CollisionChecker,
    gripper: Gripper,
    landed: TransferredGrasps,
    mu: float,
    rng: np.random.Generator,
) -> tuple[TransferredGrasps, tuple[int, int]]:
    """The landed grasps that have a collision-free pose whose jaws land on them, posed and with robust
    quality; and (collision rejected, jaw rejected) counts."""
    choice, landing = pose_contacts(caster, checker, gripper, landed.grasps.contacts, mu=mu)
    ok = landing.landed
    collision = int((~choice.collision_free).sum())
    jaw = int((choice.collision_free & ~ok).sum())
    kept = landed.take(ok)
    pose = landing.pose[ok]
    robust = robust_quality(caster, gripper, pose, mu, rng)
    # the contacts reported are where the pads stop at the recentred pose
    return replace(kept, grasps=landing.grasps.take(ok), pose=pose, robust_quality=robust), (collision, jaw)


def _shortlist(
    service: Service,
    session: Session,
    segmentation: Segmentation,
    top_k: int,
    method: str,
    excluded: set[int],
) -> list[list[tuple[int, float]]]:
    """Per query part, the stored (part id, volume difference) nearest by the study's metric.

    gtp's ranking re-orders a shortlist SHORTLIST_FACTOR times longer than the top_k it keeps.
    """
    table = service.index.table(session)
    left_out = np.isin(table.object_ids, np.array(sorted(excluded), dtype=np.int64))  # (N,) bool
    length = top_k * SHORTLIST_FACTOR if method == "gtp" else top_k
    shortlists: list[list[tuple[int, float]]] = []
    for part in segmentation.parts:
        order, distances = rank_parts(occupancy_bits(part.superquadric), table.bits, length, left_out)
        ids = table.part_ids[order]
        shortlists.append([(int(i), float(d)) for i, d in zip(ids, distances, strict=True)])
    return shortlists


def _rank(
    segmentation: Segmentation,
    shortlists: list[list[tuple[int, float]]],
    stored: dict[int, SourcePart],
    top_k: int,
    method: str,
    gripper_width: float,
) -> list[list[_Ranked]]:
    """Per query part, its top_k stored parts: the shortlist's order ('paper') or gtp's re-rank."""
    ranked = []
    for part, shortlist in zip(segmentation.parts, shortlists, strict=True):
        present = [(i, d) for i, d in shortlist if i in stored]
        if method != "gtp":
            ranked.append([_Ranked(i, d, None, _rigid_fit(stored[i], gripper_width)) for i, d in present])
            continue
        chosen = rank_candidates(
            part.superquadric,
            part.points,
            [(stored[i].superquadric, stored[i].points) for i, _ in present],
            np.array([d for _, d in present]),
            np.array([i for i, _ in present], dtype=np.int64),
            top_k,
            [_spans(stored[i].grasps) for i, _ in present],
            gripper_width,
            candidate_d2=np.stack([stored[i].d2 for i, _ in present]) if present else None,
        )
        ranked.append([_Ranked(present[r.index][0], r.score, r.alignment, r.fit_share) for r in chosen])
    return ranked


def _spans(grasps: Grasps) -> np.ndarray:
    """(g, 3) float c2 - c1 of each grasp."""
    return grasps.contacts[:, 1] - grasps.contacts[:, 0]


def _rigid_fit(source: SourcePart, gripper_width: float) -> float:
    return fit_share(_spans(source.grasps), np.eye(3), gripper_width)


def _match_of(part: Part, ranked: _Ranked, source: SourcePart) -> Match:
    ratio = part_size(source.superquadric) / max(part_size(part.superquadric), tol.TINY)
    return Match(
        ranked.part_id, source.object_id, source.object_name, ranked.distance, ratio, ranked.fit_share,
        AVOID_TAG in source.tags,
    )  # fmt: skip


def _carry_over(
    mesh: trimesh.Trimesh,
    caster: RayCaster,
    segmentation: Segmentation,
    ranked: list[list[_Ranked]],
    stored: dict[int, SourcePart],
    *,
    gripper_width: float,
    mu: float,
    method: str,
) -> tuple[TransferredGrasps, int]:
    """Every matched stored part's grasps carried onto its query part: the valid ones, and how many tried.

    Parts tagged 'avoid' are skipped; grasps tagged 'avoid' are carried (they count in attempted) but
    dropped once landed."""
    found: list[TransferredGrasps] = []
    attempted = 0
    plan = _carry_plan(segmentation, ranked, stored)
    for part, part_ranked, takes in zip(segmentation.parts, ranked, plan, strict=True):
        for match, take in zip(part_ranked, takes, strict=True):
            if take == 0:
                continue
            source = stored[match.part_id]
            carried = transfer_grasps(
                source.superquadric, source.grasps.take(np.arange(take)), part.superquadric, mesh,
                part.face_indices, gripper_width=gripper_width, mu=mu, method=method, caster=caster,
                source_points=source.points, target_points=part.points, alignment=match.alignment,
            )  # fmt: skip
            attempted += carried.attempted
            landed = _landed(carried, source, part.index, match.part_id)
            if len(landed.grasps):
                found.append(landed)
    return TransferredGrasps.concatenate(found), attempted


def _carry_plan(
    segmentation: Segmentation, ranked: list[list[_Ranked]], stored: dict[int, SourcePart]
) -> list[list[int]]:
    """Per query part and match, how many of the source's stored grasps (a prefix) to carry.

    Every one when all together are at most MAX_CARRIED; otherwise each query part with something to
    carry gets MAX_CARRIED // parts, shared over its matches in rank order (water-filling: an equal
    share each, what a short source leaves going to the next). A source tagged 'avoid' gives none.
    """
    counts = []
    for part, part_ranked in zip(segmentation.parts, ranked, strict=True):
        sources = [stored[m.part_id] for m in part_ranked]
        counts.append([0 if part.n_faces == 0 or AVOID_TAG in s.tags else len(s.grasps) for s in sources])
    if sum(map(sum, counts)) <= MAX_CARRIED:
        return counts
    active = sum(1 for c in counts if sum(c) > 0)
    return [_water_fill(c, MAX_CARRIED // active) for c in counts]


def _water_fill(capacity: list[int], budget: int) -> list[int]:
    """Shares of budget over sources in order, at most each one's capacity, as equal as they allow."""
    take = [0] * len(capacity)
    left = min(budget, sum(capacity))
    while left > 0:
        open_ = [i for i, c in enumerate(capacity) if take[i] < c]
        step = max(1, left // len(open_))
        for i in open_:
            give = min(step, capacity[i] - take[i], left)
            take[i] += give
            left -= give
            if left == 0:
                break
    return take


def _landed(carried: TransferResult, source: SourcePart, part: int, part_id: int) -> TransferredGrasps:
    """The valid carried grasps of one source part on query part `part`, with what their sources knew;
    those whose source grasp is tagged 'avoid' dropped."""
    index = carried.source_index  # (v,) into the source's grasps
    tags = source.grasp_tags[index]
    keep = np.array([AVOID_TAG not in t for t in tags], dtype=bool)
    k = len(index)
    faithful = carried.faithful
    landed_tags = _objects(k, None)
    for i in range(k):
        landed_tags[i] = source.tags | tags[i] if faithful[i] else source.tags
    found = TransferredGrasps(
        carried.grasps,
        np.full(k, part),
        np.where(faithful, TRANSFERRED, ADAPTED),
        np.full(k, part_id),
        source.grasp_ids[index],
        carried.turn_deg,
        carried.shift_m,
        np.full((k, 4, 4), np.nan),
        np.full(k, np.nan),
        source.trials[index],
        source.successes[index],
        landed_tags,
        _objects(k, source.category),
        np.full(k, np.nan),
    )
    return found.take(keep)


def _top_up(
    mesh: trimesh.Trimesh,
    caster: RayCaster,
    checker: CollisionChecker,
    segmentation: Segmentation,
    carried: TransferredGrasps,
    per_part: int,
    wanted: int,
    gripper: Gripper,
    mu: float,
    seed: int,
) -> TransferredGrasps:
    """Robot grasps planned on each query part still short of per_part valid grasps, and on the parts by
    area while the response would hold fewer than `wanted`; each keeps both contacts on its part."""
    counts = np.bincount(carried.query_part, minlength=len(segmentation.parts))
    rng = np.random.default_rng(seed)
    planned: list[TransferredGrasps] = []
    total = int(counts.sum())
    by_area = sorted(segmentation.parts, key=lambda p: -float(mesh.area_faces[p.face_indices].sum()))
    for part in by_area:
        need = max(per_part - int(counts[part.index]), wanted - total, 0)
        if part.n_faces == 0 or need == 0:
            continue
        result = plan_robot_grasps(
            mesh, need, gripper, mu, rng=rng, caster=caster, checker=checker, faces=part.face_indices
        )
        mine = result.grasps.take(assign_grasps(result.grasps.grasps, segmentation.face_labels) == part.index)
        planned.append(TransferredGrasps.planned(mine, part.index))
        total += len(mine)
    return TransferredGrasps.concatenate(planned)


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
