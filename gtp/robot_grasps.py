"""Robot-ready grasps: planning with collision-free gripper poses and robust quality; scoring given poses."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields

import numpy as np
import trimesh

from gtp import tol
from gtp.budget import check_budget
from gtp.grasps import DEFAULT_MU, Grasps, grasp_quality, plan_in_rounds, sample_grasp_candidates
from gtp.gripper import Gripper, get_gripper
from gtp.hand import approach_q, hand_of
from gtp.poses import CLOSING_MARGIN, CollisionChecker, PoseChoice, choose_poses
from gtp.rays import RayCaster
from gtp.robust import RobustModel, robust_quality
from gtp.sweep import PadStops, close_pads


@dataclass(frozen=True)
class RobotGrasps:
    """k grasps with the gripper pose that executes each.

    grasps         : Grasps (contacts, normals, quality, faces)
    pose           : (k, 4, 4) float mesh_from_gripper, x through both contacts, centre at their midpoint
    clearance      : (k,) float lower bound on the opened gripper's distance to the object (metres)
    robust_quality : (k,) float in [0, 1]
    """

    grasps: Grasps
    pose: np.ndarray
    clearance: np.ndarray
    robust_quality: np.ndarray

    def __len__(self) -> int:
        return len(self.grasps)

    @property
    def approach(self) -> np.ndarray:
        """(k, 3) float approach directions: the poses' z axes."""
        return self.pose[:, :3, 2]

    def take(self, index: np.ndarray) -> RobotGrasps:
        """The grasps at an (s,) int index or a (k,) bool mask."""
        return RobotGrasps(
            self.grasps.take(index), self.pose[index], self.clearance[index], self.robust_quality[index]
        )


@dataclass(frozen=True)
class RobotPlanResult:
    """Planned robot grasps, best robust quality first, and what happened to the candidates.

    stats: candidates (pairs drawn), antipodal (valid antipodal pairs), checked (antipodal pairs given a
    pose search), collision_rejected (no collision-free roll), jaw_rejected (closing along the pose meets
    other material before the planned contacts), kept.
    """

    grasps: RobotGrasps
    stats: dict[str, int]
    timing_ms: dict[str, float] = field(default_factory=dict)


# The most candidate pairs one planning round draws.
MAX_ROUND = 4096
# Recentring rounds at most, and how near the TCP the pads' contacts must straddle it after them (metres).
RECENTRE_ROUNDS = 3
RECENTRE_TOL = 0.0015


@dataclass(frozen=True)
class Landing:
    """Where the pads of k poses stop after the hand is recentred on their first touch.

    pose : (k, 4, 4) the recentred poses; grasps : Grasps at the pad contacts (quality at them);
    width : (k,) pad separation at the stop; landed : (k,) bool, the recentred pose is collision-free
    along its sweep, both pads touch, the contacts straddle the TCP and reach force closure
    """

    pose: np.ndarray
    grasps: Grasps
    width: np.ndarray
    landed: np.ndarray


def land_on_pads(
    caster: RayCaster,
    checker: CollisionChecker,
    gripper: Gripper,
    poses: np.ndarray,
    ask: np.ndarray,
    mu: float = DEFAULT_MU,
) -> Landing:
    """Close the pads at the (k, 4, 4) poses where ask, recentre the hand on where they first touch (the TCP
    moved to the contacts' midpoint, the flange at the depth for the width there), and close again."""
    hand = hand_of(gripper)
    q0 = approach_q(gripper, hand)
    poses = np.array(poses, dtype=np.float64).reshape(-1, 4, 4)
    k = len(poses)
    contacts = np.full((k, 2, 3), np.nan)
    normals = np.zeros((k, 2, 3))
    faces = np.full((k, 2), -1, dtype=np.int64)
    width = np.zeros(k)
    landed = np.zeros(k, dtype=bool)
    rows = np.flatnonzero(np.asarray(ask, dtype=bool))
    if len(rows):
        stops = close_pads(caster, hand, poses[rows], q0)
        rows, stops = rows[stops.closed], _take(stops, stops.closed)
        moved = poses[rows].copy()
        z = moved[:, :3, 2]
        for _ in range(RECENTRE_ROUNDS):
            # the TCP to the contacts' midpoint, the flange at the depth for the width there
            moved[:, :3, 3] = (
                np.nan_to_num(stops.contacts.mean(axis=1)) - hand.tcp_depth(stops.width)[:, None] * z
            )
            stops = close_pads(caster, hand, moved, q0)
            tcp = moved[:, :3, 3] + hand.tcp_depth(stops.width)[:, None] * z
            off = np.linalg.norm(np.nan_to_num(stops.contacts.mean(axis=1), nan=np.inf) - tcp, axis=1)
            if np.all(~stops.closed | (off <= RECENTRE_TOL)):
                break
        ok = stops.closed & (off <= RECENTRE_TOL)
        ok &= stops.width <= min(gripper.max_opening, hand.max_opening) - 2 * CLOSING_MARGIN
        quality = grasp_quality(np.nan_to_num(stops.contacts), stops.normals, mu, moved[:, :3, 0])
        ok &= quality > 0
        if ok.any():
            ok[ok] = ~checker.collides(gripper, moved[ok], stops.q[ok])
        poses[rows] = moved
        contacts[rows], normals[rows], faces[rows] = stops.contacts, stops.normals, stops.faces
        width[rows] = stops.width
        landed[rows] = ok
    quality = np.where(landed, grasp_quality(np.nan_to_num(contacts), normals, mu, poses[:, :3, 0]), 0.0)
    return Landing(poses, Grasps(contacts, normals, quality, faces), width, landed)


def _take(stops: PadStops, index: np.ndarray) -> PadStops:
    return PadStops(*(getattr(stops, f.name)[index] for f in fields(PadStops)))


def pose_contacts(
    caster: RayCaster,
    checker: CollisionChecker,
    gripper: Gripper,
    contacts: np.ndarray,
    *,
    rolls: int = tol.ROLLS,
    mu: float = DEFAULT_MU,
) -> tuple[PoseChoice, Landing]:
    """The PoseChoice of (k, 2, 3) contact pairs, and the Landing of the chosen poses: the pads closed
    at each free pose, the hand recentred on their contacts (Landing.landed says which made it)."""
    contacts = np.asanyarray(contacts, dtype=np.float64).reshape(-1, 2, 3)
    choice = choose_poses(checker, gripper, contacts, rolls=rolls)
    return choice, land_on_pads(caster, checker, gripper, choice.pose, choice.collision_free, mu)


def plan_robot_grasps(
    mesh: trimesh.Trimesh,
    n: int,
    gripper: Gripper | str | None = None,
    mu: float = DEFAULT_MU,
    *,
    rng: np.random.Generator,
    caster: RayCaster | None = None,
    checker: CollisionChecker | None = None,
    faces: np.ndarray | None = None,
    model: RobustModel | None = None,
    rolls: int = tol.ROLLS,
    max_rounds: int = 6,
) -> RobotPlanResult:
    """RobotPlanResult with up to n robust, collision-free grasps on the mesh, best robust quality first.

    Antipodal candidates (gtp.grasps.sample_grasp_candidates) are given a pose search best quality first,
    in rounds, until 2n have a collision-free pose whose jaws land on their contacts; robust quality ranks
    those (quality breaks ties). faces: optional subset jaw 1 is drawn from.
    """
    gripper = get_gripper(gripper)
    start = time.perf_counter()
    search = _PoseSearch(caster or RayCaster(mesh), checker or CollisionChecker(mesh), gripper, rolls)
    kept: list[RobotGrasps] = []
    total = 0
    size = max(8 * n, 256)
    drawn = 0
    for _ in range(max_rounds):
        check_budget()
        candidates = search.sample(size, mu, rng, faces)
        kept.append(search.pose(candidates, 2 * n - total, chunk=max(n, 32)))
        total += len(kept[-1])
        drawn += size
        if total >= 2 * n:
            break
        # where few candidates find a pose (thin walls the hand cannot reach round), draw more next time
        yield_rate = max(total / drawn, 1.0 / drawn)
        size = int(min(MAX_ROUND, max(size, 1.5 * (2 * n - total) / yield_rate)))
    t0 = time.perf_counter()
    found = _with_robust_quality(search, _concatenate(kept), mu, rng, model)
    robust_s = time.perf_counter() - t0
    result = found.take(_best_robust_first(found)[:n])
    stats = {**search.stats, "kept": len(result)}
    done = time.perf_counter()
    timing = {"poses": search.seconds * 1e3, "robust": robust_s * 1e3, "total": (done - start) * 1e3}
    return RobotPlanResult(result, stats, timing)


def plan_part_robot_grasps(
    mesh: trimesh.Trimesh,
    face_labels: np.ndarray,
    per_part: int,
    gripper: Gripper | str | None = None,
    mu: float = DEFAULT_MU,
    *,
    rng: np.random.Generator,
    caster: RayCaster | None = None,
    checker: CollisionChecker | None = None,
    model: RobustModel | None = None,
    rolls: int = tol.ROLLS,
    max_rounds: int = 8,
) -> list[RobotGrasps]:
    """Robot grasps per part (list index = part index), at most per_part each, best robust quality first.

    As gtp.grasps.plan_part_grasps: candidates are drawn on the whole object (jaw 1 from the parts still
    short of 2 per_part posed grasps) and assigned to the part holding both contacts, so the pose search
    and the jaw check see the whole object. Robust quality is estimated once for every part's grasps.
    """
    search = _PoseSearch(caster or RayCaster(mesh), checker or CollisionChecker(mesh), gripper, rolls)
    found = plan_in_rounds(
        face_labels,
        per_part,
        lambda m, faces: search.sample(m, mu, rng, faces),
        lambda mine, wanted: search.pose(mine, wanted, chunk=max(per_part, 32)),
        max_rounds,
    )
    merged = [_concatenate(f) for f in found]
    robust = _with_robust_quality(search, _concatenate(merged), mu, rng, model).robust_quality
    bounds = np.cumsum([0, *(len(g) for g in merged)])
    out = []
    for i, grasps in enumerate(merged):
        scored = RobotGrasps(grasps.grasps, grasps.pose, grasps.clearance, robust[bounds[i] : bounds[i + 1]])
        out.append(scored.take(_best_robust_first(scored)[:per_part]))
    return out


class _PoseSearch:
    """Antipodal candidates on one mesh and their pose search for one gripper, with running stats."""

    def __init__(
        self, caster: RayCaster, checker: CollisionChecker, gripper: Gripper | str | None, rolls: int
    ) -> None:
        self.caster, self.checker, self.gripper, self.rolls = caster, checker, get_gripper(gripper), rolls
        self.stats = dict.fromkeys(("candidates", "antipodal", "checked", "collision_rejected"), 0)
        self.stats["jaw_rejected"] = 0
        self.seconds = 0.0
        self.mu = DEFAULT_MU

    def sample(self, m: int, mu: float, rng: np.random.Generator, faces: np.ndarray | None) -> Grasps:
        """The valid antipodal pairs among m candidates, best quality first."""
        self.mu = mu
        valid, candidates = sample_grasp_candidates(
            self.caster, m, gripper_width=self.gripper.max_opening, mu=mu, rng=rng, faces=faces
        )
        candidates = candidates.take(valid).best_first()
        self.stats["candidates"] += m
        self.stats["antipodal"] += len(candidates)
        return candidates

    def pose(self, candidates: Grasps, want: int, *, chunk: int) -> RobotGrasps:
        """Up to about `want` of the candidates, in their order, with a collision-free pose that lands.

        Candidates are searched in chunks of about `chunk` until `want` have been found; clearance is
        that of the chosen pose and robust quality is left at 0 (see _with_robust_quality).
        """
        kept: list[RobotGrasps] = []
        total = 0
        for rows in np.array_split(np.arange(len(candidates)), max(1, len(candidates) // chunk)):
            if total >= want or len(rows) == 0:
                break
            t0 = time.perf_counter()
            found = candidates.take(rows)
            choice, landing = pose_contacts(
                self.caster, self.checker, self.gripper, found.contacts, rolls=self.rolls, mu=self.mu
            )
            landed = landing.landed
            self.seconds += time.perf_counter() - t0
            self.stats["checked"] += len(found)
            self.stats["collision_rejected"] += int((~choice.collision_free).sum())
            self.stats["jaw_rejected"] += int((choice.collision_free & ~landed).sum())
            k = int(landed.sum())
            kept.append(
                RobotGrasps(
                    landing.grasps.take(landed), landing.pose[landed], choice.clearance[landed], np.zeros(k)
                )
            )
            total += k
        return _concatenate(kept)


def _concatenate(items: list[RobotGrasps]) -> RobotGrasps:
    """The robot grasps of every item, in order."""
    items = [g for g in items if len(g)]
    if not items:
        return RobotGrasps(Grasps.empty(), np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0))
    return RobotGrasps(
        Grasps.concatenate([g.grasps for g in items]),
        np.concatenate([g.pose for g in items]),
        np.concatenate([g.clearance for g in items]),
        np.concatenate([g.robust_quality for g in items]),
    )


def _with_robust_quality(
    search: _PoseSearch, found: RobotGrasps, mu: float, rng: np.random.Generator, model: RobustModel | None
) -> RobotGrasps:
    """The grasps with robust quality estimated at their poses, all in one ray batch."""
    robust = robust_quality(search.caster, search.gripper, found.pose, mu, rng, model)
    return RobotGrasps(found.grasps, found.pose, found.clearance, robust)


def _best_robust_first(found: RobotGrasps) -> np.ndarray:
    """(k,) int order: best robust quality first, quality breaking ties."""
    return np.lexsort((-found.grasps.quality, -found.robust_quality))


@dataclass(frozen=True)
class PoseEvaluation:
    """Given gripper poses scored on a mesh, one row per pose in the order given.

    closed         : (k,) bool, both jaws met the surface within the opening (contacts NaN where not)
    contacts       : (k, 2, 3) float; normals : (k, 2, 3) float; width : (k,) float (0 where not closed)
    collision_free : (k,) bool, the gripper opened to max_opening at the pose misses the object
    quality        : (k,) float; robust_quality : (k,) float in [0, 1]
    valid          : (k,) bool, closed, collision-free, 0 < width <= max_opening, segment through material,
                     quality > 0 (API.md's valid, v2)
    faces          : (k, 2) int the faces the jaws closed on (-1 where not closed)
    """

    pose: np.ndarray
    closed: np.ndarray
    contacts: np.ndarray
    normals: np.ndarray
    width: np.ndarray
    collision_free: np.ndarray
    quality: np.ndarray
    robust_quality: np.ndarray
    valid: np.ndarray
    faces: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.closed)

    def contact_list(self) -> list[np.ndarray | None]:
        """Per pose, the (2, 3) contacts, or None where the jaws close on nothing."""
        return [c if ok else None for c, ok in zip(self.contacts, self.closed, strict=True)]


class PoseError(ValueError):
    """Given poses are not rigid transforms; the message names the first bad one."""


def rigid_poses(poses: np.ndarray) -> np.ndarray:
    """(k,) bool: each (k, 4, 4) pose is finite, rigid and right-handed, its last row 0 0 0 1."""
    poses = np.asanyarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    rotation = poses[:, :3, :3]
    gram = np.einsum("kji,kjl->kil", rotation, rotation) - np.eye(3)
    bad = ~np.isfinite(poses).all(axis=(1, 2))
    bad |= np.abs(np.nan_to_num(gram, nan=np.inf)).max(axis=(1, 2), initial=0.0) > tol.POSE_ORTHONORMAL
    bad |= np.nan_to_num(np.linalg.det(rotation)) <= 0
    bad |= (
        np.abs(np.nan_to_num(poses[:, 3] - [0.0, 0.0, 0.0, 1.0], nan=np.inf)).max(axis=1, initial=0.0)
        > tol.POSE_ROW
    )
    return ~bad


def _check_poses(poses: np.ndarray) -> None:
    """Raise PoseError unless every (k, 4, 4) pose is finite, rigid and right-handed."""
    bad = ~rigid_poses(poses)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise PoseError(
            f"pose {i} is not a rigid transform: its 3x3 block must be a rotation (orthonormal, det +1) "
            "and its last row 0 0 0 1"
        )


def evaluate_poses(
    mesh: trimesh.Trimesh,
    poses: np.ndarray,
    gripper: Gripper | str | None = None,
    mu: float = DEFAULT_MU,
    *,
    rng: np.random.Generator,
    caster: RayCaster | None = None,
    checker: CollisionChecker | None = None,
    model: RobustModel | None = None,
) -> PoseEvaluation:
    """PoseEvaluation of (k, 4, 4) mesh_from_gripper poses: where the jaws close, collision, qualities.

    The jaws start at the max opening and close along the pose's x axis through its grasp centre; each
    stops at the first surface it meets.
    """
    gripper = get_gripper(gripper)
    poses = np.asanyarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    _check_poses(poses)
    caster = caster or RayCaster(mesh)
    checker = checker or CollisionChecker(mesh)
    hand = hand_of(gripper)
    stops = close_pads(caster, hand, poses, approach_q(gripper, hand))
    closed = stops.closed
    collision_free = ~stops.inside
    if len(poses):
        collision_free &= ~checker.collides(gripper, poses, stops.q)
    contacts = np.where(closed[:, None, None], stops.contacts, np.nan)
    normals = np.where(closed[:, None, None], stops.normals, np.nan)
    axes = poses[:, :3, 0]
    quality = np.where(closed, grasp_quality(np.nan_to_num(contacts), np.nan_to_num(normals), mu, axes), 0.0)
    robust = robust_quality(caster, gripper, poses, mu, rng, model)
    # width as for planned grasps: the distance between the contacts (within a fraction of a millimetre
    # of the pads' separation at the stop, the contacts being on the pads' closing line)
    width = np.where(closed, np.linalg.norm(np.nan_to_num(contacts[:, 1] - contacts[:, 0]), axis=1), 0.0)
    return PoseEvaluation(
        pose=poses,
        closed=closed,
        contacts=contacts,
        normals=normals,
        width=width,
        collision_free=collision_free,
        quality=quality,
        robust_quality=np.where(closed, robust, 0.0),
        valid=closed & collision_free & (quality > 0) & (width > 0),
        faces=np.where(closed[:, None], stops.faces, -1),
    )
