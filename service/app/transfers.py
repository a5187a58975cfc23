"""The transfer use-case: gtp.pipeline.transfer_onto with the stored parts as its part library.

The store answers gtp's PartLibrary (gtp.library): the shortlist from the in-memory part index, the parts
from the database, each read in its own short session. With GTP_PRIOR=learned the success model the
stored trials teach (service.app.success_model) is the request's prior until the caller gives one. `gtp eval`
calls `transfer_mesh` on the same code path as POST /transfer.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from dataclasses import replace

import numpy as np
import trimesh

from gtp.library import LibraryPart, Shortlist, shortlist_table
from gtp.outcome import TransferOutcome
from gtp.pipeline import TransferRequest, transfer_onto
from service.app.success_model import query_prior
from service.app.usecases import Service
from service.errors import InvalidInput
from service.infra.mesh_cache import Prepared
from service.store import repositories


class StoredLibrary:
    """The stored parts as a gtp PartLibrary."""

    def __init__(self, service: Service) -> None:
        self.service = service

    def shortlist(
        self, descriptors: Sequence[np.ndarray], length: int, excluded: frozenset[int]
    ) -> list[Shortlist]:
        with self.service.db.read() as session:
            table = self.service.index.table(session)
        return shortlist_table(table.part_ids, table.object_ids, table.bits, descriptors, length, excluded)

    def parts(self, part_ids: Iterable[int]) -> dict[int, LibraryPart]:
        wanted = {int(i) for i in part_ids}
        with self.service.db.read() as session:
            stored = repositories.source_parts(session, wanted)
        # Parts deleted through another replica since the index last grew drop out of it now.
        self.service.index.forget(wanted - set(stored))
        return stored


def transfer_mesh(service: Service, mesh: trimesh.Trimesh, request: TransferRequest) -> TransferOutcome:
    """Grasps for the mesh from the stored parts most similar to each of its parts (gtp.pipeline).

    The request's seed, when None, is GTP_SEED; an unknown method or rank_by is InvalidInput (422).
    """
    problem = request.problem()
    if problem is not None:
        raise InvalidInput(problem)
    if request.seed is None:
        request = replace(request, seed=service.settings.seed)
    assert request.seed is not None
    start = time.perf_counter()
    prepared = service.meshes.prepare(mesh, request.seed)
    segment_ms = (time.perf_counter() - start) * 1e3
    outcome = transfer_onto(prepared, StoredLibrary(service), _with_learned_prior(service, request, prepared))
    timing = {"segment": segment_ms, **outcome.timing_ms}
    timing["total"] = (time.perf_counter() - start) * 1e3
    return replace(outcome, timing_ms=timing)


def _with_learned_prior(service: Service, request: TransferRequest, prepared: Prepared) -> TransferRequest:
    """The request with the learned success model's prior on the query, when it gives no prior of its own,
    GTP_PRIOR is learned and the stored trials of the objects not excluded teach a model."""
    if request.prior is not None or service.settings.prior != "learned":
        return request
    with service.db.read() as session:
        model = service.models.model(session, set(request.exclude_object_ids))
    if model is None:
        return request
    return replace(request, prior=query_prior(model, prepared.body, request.gripper), prior_name="learned")
