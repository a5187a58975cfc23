"""A part library: the stored parts a transfer draws its grasps from (gtp.pipeline.transfer_onto).

The pipeline asks a library two things: per query part, a shortlist of part ids nearest by the study's
occupancy descriptor (gtp.similarity.occupancy_bits), and the parts themselves by id. The service
answers from its database; InMemoryLibrary answers from parts held in memory, filled from meshes.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import trimesh

from gtp.grasps import DEFAULT_MU, Grasps
from gtp.gripper import Gripper, get_gripper
from gtp.outcome import objects
from gtp.robot_grasps import plan_part_robot_grasps
from gtp.segmentation import segment_mesh
from gtp.similarity import N_BYTES, d2_counts, occupancy_bits, rank_parts
from gtp.superquadric import Superquadric

# (part id, volume difference) of each shortlisted part, nearest first.
Shortlist = list[tuple[int, float]]


@dataclass(frozen=True)
class LibraryPart:
    """A stored part as transfer reads it, in plain arrays: its superquadric, surface sample and D2
    histogram; its g grasps with (g,) int ids, (g,) object frozensets of tags and (g,) int trials and
    successes; the part's own tags and its object's id, name and category."""

    superquadric: Superquadric
    grasps: Grasps
    grasp_ids: np.ndarray
    object_id: int
    object_name: str
    points: np.ndarray
    d2: np.ndarray
    category: str | None = None
    tags: frozenset[str] = frozenset()
    grasp_tags: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=object))
    trials: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    successes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


class PartLibrary(Protocol):
    """Where a transfer finds its source parts."""

    def shortlist(
        self, descriptors: Sequence[np.ndarray], length: int, excluded: frozenset[int]
    ) -> list[Shortlist]:
        """Per descriptor ((N_BYTES,) uint8 occupancy bits of a query part), the `length` nearest parts
        of objects not in `excluded`, nearest first (ties by the library's order)."""
        ...

    def parts(self, part_ids: Iterable[int]) -> Mapping[int, LibraryPart]:
        """The parts asked for, by id; a part the library no longer holds is absent."""
        ...


def shortlist_table(
    part_ids: np.ndarray,
    object_ids: np.ndarray,
    bits: np.ndarray,
    descriptors: Sequence[np.ndarray],
    length: int,
    excluded: frozenset[int],
) -> list[Shortlist]:
    """PartLibrary.shortlist over a table of (N,) int part ids, (N,) int object ids and (N, B) uint8 bits."""
    left_out = np.isin(object_ids, np.array(sorted(excluded), dtype=np.int64))  # (N,) bool
    shortlists: list[Shortlist] = []
    for descriptor in descriptors:
        order, distances = rank_parts(descriptor, bits, length, left_out)
        ids = part_ids[order]
        shortlists.append([(int(i), float(d)) for i, d in zip(ids, distances, strict=True)])
    return shortlists


class InMemoryLibrary:
    """A PartLibrary held in memory: parts added one by one or cut from meshes with planned grasps."""

    def __init__(self) -> None:
        self._parts: dict[int, LibraryPart] = {}
        self._bits: dict[int, np.ndarray] = {}
        self._next_grasp_id = 1
        self._next_object_id = 1

    def __len__(self) -> int:
        return len(self._parts)

    def add(self, part: LibraryPart, part_id: int | None = None, descriptor: np.ndarray | None = None) -> int:
        """Hold the part under part_id (default: one more than the largest held), which is returned;
        descriptor: its occupancy bits when known (default: occupancy_bits of its superquadric).
        Shortlist ties go to the part added first."""
        part_id = max(self._parts, default=0) + 1 if part_id is None else int(part_id)
        if part_id in self._parts:
            raise ValueError(f"part id {part_id} is already held")
        self._parts[part_id] = part
        self._bits[part_id] = occupancy_bits(part.superquadric) if descriptor is None else descriptor
        self._next_object_id = max(self._next_object_id, part.object_id + 1)
        return part_id

    def add_mesh(
        self,
        mesh: trimesh.Trimesh,
        name: str,
        *,
        category: str | None = None,
        grasps_per_part: int = 32,
        gripper: Gripper | None = None,
        mu: float = DEFAULT_MU,
        seed: int = 0,
    ) -> list[int]:
        """Segment the mesh as one new object, plan robot grasps per part for the gripper (default
        preset), best robust quality first, and hold every part; their part ids in part order."""
        hand = gripper if gripper is not None else get_gripper(None)
        segmentation = segment_mesh(mesh, seed=seed)
        rng = np.random.default_rng(seed)
        planned = plan_part_robot_grasps(mesh, segmentation.face_labels, grasps_per_part, hand, mu, rng=rng)
        object_id = self._next_object_id
        ids = []
        for part in segmentation.parts:
            grasps = planned[part.index].grasps
            first = self._next_grasp_id
            self._next_grasp_id += len(grasps)
            points = np.asarray(part.points, dtype=np.float64)
            stored = LibraryPart(
                part.superquadric, grasps, np.arange(first, first + len(grasps), dtype=np.int64), object_id,
                name, points, d2_counts(points), category,
                grasp_tags=objects(len(grasps), frozenset()),
                trials=np.zeros(len(grasps), dtype=np.int64), successes=np.zeros(len(grasps), dtype=np.int64),
            )  # fmt: skip
            ids.append(self.add(stored))
        return ids

    def shortlist(
        self, descriptors: Sequence[np.ndarray], length: int, excluded: frozenset[int]
    ) -> list[Shortlist]:
        part_ids = np.fromiter(self._parts, dtype=np.int64, count=len(self._parts))
        object_ids = np.array([self._parts[i].object_id for i in part_ids.tolist()], dtype=np.int64)
        bits = (
            np.stack([self._bits[i] for i in part_ids.tolist()])
            if len(part_ids)
            else np.zeros((0, N_BYTES), dtype=np.uint8)
        )
        return shortlist_table(part_ids, object_ids, bits, descriptors, length, excluded)

    def parts(self, part_ids: Iterable[int]) -> dict[int, LibraryPart]:
        return {int(i): self._parts[int(i)] for i in part_ids if int(i) in self._parts}
