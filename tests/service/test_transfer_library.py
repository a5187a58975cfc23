"""The service is gtp's transfer with the store as its part library: the same parts held in memory give
the same answer, to the bit, without the database."""

from __future__ import annotations

import numpy as np
import sample_meshes as sm

from gtp.library import InMemoryLibrary
from gtp.pipeline import QueryMesh, TransferRequest, transfer_onto
from service.app.transfers import StoredLibrary, transfer_mesh
from service.app.usecases import read_mesh


def test_the_stored_parts_in_memory_give_the_answer_post_transfer_gives(make_client) -> None:
    client = make_client(grasps_per_part=16)
    for name, mesh in (("dumbbell", sm.dumbbell()), ("capsule", sm.capsule()), ("box", sm.box())):
        response = client.post(
            "/parts", files={"mesh": (f"{name}.stl", sm.export(mesh, "stl"))}, data={"name": name}
        )
        assert response.status_code == 201, response.text
    service = client.app.state.service
    data = sm.export(sm.capsule(0.09, 0.021), "stl")
    query = read_mesh(service, data, "stl").mesh
    served = transfer_mesh(service, query, TransferRequest(max_grasps=40))
    assert served.valid > 0, "the stored capsule gives grasps"

    with service.db.read() as session:
        table = service.index.table(session)
    stored = StoredLibrary(service).parts(table.part_ids.tolist())
    library = InMemoryLibrary()
    for part_id, bits in zip(table.part_ids.tolist(), table.bits, strict=True):
        library.add(stored[part_id], part_id=part_id, descriptor=bits)
    alone = transfer_onto(QueryMesh.of(query, service.settings.seed), library, TransferRequest(max_grasps=40))

    assert np.array_equal(alone.grasps.contacts, served.grasps.contacts)
    assert np.array_equal(alone.source_grasp_id, served.source_grasp_id)
    assert np.array_equal(alone.predicted_success, served.predicted_success, equal_nan=True)
    assert [[m.part_id for m in ms] for ms in alone.matches] == [
        [m.part_id for m in ms] for ms in served.matches
    ]
    assert (alone.attempted, alone.valid, alone.prior) == (served.attempted, served.valid, served.prior)
    body = client.post("/transfer", files={"mesh": ("q.stl", data)}, data={"max_grasps": 40}).json()
    assert np.allclose(np.array([g["contacts"] for g in body["grasps"]]), served.grasps.contacts, atol=1e-6)
