"""The in-memory ranking index grows in place and always equals a fresh load of the table."""

from __future__ import annotations

import numpy as np
import sample_meshes as sm

from gtp.similarity import N_BYTES
from service.infra.part_index import PartIndex


def _same(a, b) -> bool:  # type: ignore[no-untyped-def]
    return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in ("part_ids", "object_ids", "bits"))


def test_growth_appends_without_touching_what_a_reader_holds(client) -> None:
    service = client.app.state.service
    post = {"grasps_per_part": "2"}
    client.post(
        "/parts", files={"mesh": ("a.stl", sm.export(sm.capsule(), "stl"))}, data={"name": "a", **post}
    )
    index = PartIndex(N_BYTES)
    with service.db.read() as session:
        before = index.table(session)
        held = before.bits.copy()
    for i, mesh in enumerate((sm.box(), sm.dumbbell())):
        files = {"mesh": (f"{i}.stl", sm.export(mesh, "stl"))}
        assert client.post("/parts", files=files, data={"name": str(i), **post}).status_code == 201
        with service.db.read() as session:
            grown = index.table(session)
            fresh = PartIndex(N_BYTES).table(session)
        assert _same(grown, fresh) and len(grown.part_ids) > len(before.part_ids)
    assert np.array_equal(before.bits, held)  # a table handed out earlier is never written
    index.forget_object(int(grown.object_ids[0]))
    with service.db.read() as session:
        assert int(grown.object_ids[0]) not in index.table(session).object_ids
