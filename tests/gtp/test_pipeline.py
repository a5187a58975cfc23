"""gtp's transfer on its own: an in-memory part library filled from meshes, no database, through
gtp.pipeline.transfer_onto, the entry point POST /transfer calls with the store as the library."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from gtp.library import InMemoryLibrary
from gtp.outcome import PLANNED
from gtp.pipeline import QueryMesh, TransferRequest, transfer_onto


@pytest.fixture(scope="module")
def library() -> InMemoryLibrary:
    library = InMemoryLibrary()
    library.add_mesh(trimesh.creation.capsule(height=0.10, radius=0.02), "capsule", grasps_per_part=16)
    library.add_mesh(trimesh.creation.box((0.04, 0.06, 0.10)), "box", grasps_per_part=16)
    return library


@pytest.fixture(scope="module")
def query() -> QueryMesh:
    return QueryMesh.of(trimesh.creation.capsule(height=0.09, radius=0.021))


def test_grasps_are_carried_from_the_library_onto_the_query(
    library: InMemoryLibrary, query: QueryMesh
) -> None:
    outcome = transfer_onto(query, library, TransferRequest(max_grasps=30))
    carried = outcome.origin != PLANNED
    assert outcome.attempted > 0 and outcome.valid > 0
    assert carried.any(), "a capsule in the library gives grasps to a capsule query"
    held = set(library.parts(range(1, len(library) + 1)))
    assert set(outcome.source_part_id[carried].tolist()) <= held
    best = [ms[0].object_name for ms in outcome.matches if ms]
    assert best and set(best) == {"capsule"}, "the capsule is nearer to a capsule than the box is"
    assert 0 < len(outcome.grasps) <= 30
    # every returned grasp lies on the query's surface and fits the hand
    _, distance, _ = trimesh.proximity.closest_point(query.mesh, outcome.grasps.contacts.reshape(-1, 3))
    assert distance.max() < 1e-4
    widths = np.linalg.norm(outcome.grasps.contacts[:, 1] - outcome.grasps.contacts[:, 0], axis=1)
    assert np.all(widths <= TransferRequest().gripper.max_opening + 1e-9)


def test_excluded_objects_give_nothing_and_the_answer_is_planned(
    library: InMemoryLibrary, query: QueryMesh
) -> None:
    everything = frozenset(p.object_id for p in library.parts(range(1, len(library) + 1)).values())
    outcome = transfer_onto(query, library, TransferRequest(max_grasps=30, exclude_object_ids=everything))
    assert outcome.attempted == 0 and all(ms == [] for ms in outcome.matches)
    assert len(outcome.grasps) > 0 and np.all(outcome.origin == PLANNED)


def test_the_same_request_gives_the_same_grasps(library: InMemoryLibrary, query: QueryMesh) -> None:
    request = TransferRequest(max_grasps=20, seed=3)
    first, second = transfer_onto(query, library, request), transfer_onto(query, library, request)
    assert np.array_equal(first.grasps.contacts, second.grasps.contacts)
    assert np.array_equal(first.source_grasp_id, second.source_grasp_id)


def test_an_unknown_method_is_refused_before_any_work(library: InMemoryLibrary, query: QueryMesh) -> None:
    with pytest.raises(ValueError, match="method 'nope' is not known"):
        transfer_onto(query, library, TransferRequest(method="nope"))
