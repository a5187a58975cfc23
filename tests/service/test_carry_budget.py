"""The cap on stored grasps carried onto one query: below it everything matched is carried; above it each
query part gets an equal share, split over its matches in rank order, best stored grasps first."""

from __future__ import annotations

import sample_meshes as sm

from gtp.carry import water_fill
from gtp.pipeline import TransferRequest
from service.app.transfers import transfer_mesh
from service.app.usecases import read_mesh


def test_shares_are_equal_and_a_short_source_passes_its_rest_on() -> None:
    assert water_fill([64, 64, 64], 150) == [50, 50, 50]
    assert water_fill([10, 100, 100], 150) == [10, 70, 70]
    assert water_fill([64, 64, 64], 1000) == [64, 64, 64]
    assert water_fill([0, 5, 64], 30) == [0, 5, 25]
    assert sum(water_fill([7, 9, 11], 20)) == 20


def _stored(client) -> None:
    for name, mesh in (("dumbbell", sm.dumbbell()), ("capsule", sm.capsule())):
        response = client.post(
            "/parts", files={"mesh": (f"{name}.stl", sm.export(mesh, "stl"))}, data={"name": name}
        )
        assert response.status_code == 201, response.text


def test_a_query_over_the_cap_carries_at_most_the_cap(make_client) -> None:
    client = make_client(grasps_per_part=16)
    _stored(client)
    service = client.app.state.service
    data = sm.export(sm.dumbbell(), "stl")
    query = read_mesh(service, data, "stl").mesh  # as POST /transfer reads it
    everything = transfer_mesh(service, query, TransferRequest()).attempted
    capped = transfer_mesh(service, query, TransferRequest(max_carried=everything // 2))
    assert 0 < capped.attempted <= everything // 2
    assert len(capped.grasps), "the capped transfer still returns grasps"
    assert transfer_mesh(service, query, TransferRequest(max_carried=everything)).attempted == everything
    # POST /transfer carries with the default cap, the same as the entry point's default request
    response = client.post("/transfer", files={"mesh": ("q.stl", data)})
    assert response.json()["stats"]["attempted"] == everything
