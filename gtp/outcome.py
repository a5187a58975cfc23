"""What a transfer returns: grasps on the query with where each came from, and the query's matches.

One result type from gtp.pipeline to the HTTP response (service's views map it once). Every returned grasp
reports its source grasp's outcomes, a predicted success, its tags (the source grasp's and source part's
for 'transferred' grasps; the source part's only for 'adapted' ones, which landed too far from their
source grasp for its tags to hold; none when planned) and the source object's category.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from gtp.grasps import Grasps
from gtp.robot_grasps import RobotGrasps
from gtp.segmentation import Segmentation

# Origins of a returned grasp: carried over faithfully from a stored grasp; seeded by a stored grasp
# but landed beyond the fidelity limits (gtp.transfer.is_faithful); planned on the query itself.
ORIGINS = ("transferred", "adapted", "planned")
TRANSFERRED, ADAPTED, PLANNED = range(3)
# A match says so when the stored part is more than SIZE_MISMATCH times larger or smaller than the
# query part, or fewer than POOR_FIT of its grasps fit the gripper once mapped onto it.
SIZE_MISMATCH = 2.0
POOR_FIT = 0.5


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
            robot.robust_quality, zero, zero, objects(k, frozenset()), objects(k, None), nan,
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


# The prior mean of predicted success (TransferRequest.prior): one value for every grasp, a function of
# the posed grasps giving each one's (for example a gtp.knowledge.SuccessModel of their features), or None
# for each grasp's robust quality on the query.
Prior = float | Callable[[TransferredGrasps], np.ndarray] | None


@dataclass(frozen=True, kw_only=True)
class TransferOutcome(TransferredGrasps):
    """Grasps for a query mesh, carried over from stored parts or planned where transfer fell short.

    The grasps (TransferredGrasps) are the valid ones, best first by rank_by (each part's best
    min_grasps_per_part kept), and:
    segmentation    : the query's parts
    matches         : per query part, its ranked stored parts
    rank_by         : what ordered the grasps
    prior           : the prior mean of predicted success: 'learned' (a success model's), 'robust_quality'
                      or 'given' (gtp.pipeline.TransferRequest.prior and prior_name)
    pooled          : whether grasps planned on the whole query competed with the carried ones, all
                      rated by the learned model (TransferRequest.pool_carried); then no part keeps a
                      reserved share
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


def objects(k: int, value: object) -> np.ndarray:
    """(k,) object array holding value in every row."""
    out = np.empty(k, dtype=object)
    for i in range(k):
        out[i] = value
    return out
