"""The query-mesh cache: a mesh sent again is not segmented again, and gets exactly the same answer."""

from __future__ import annotations

import pytest
import sample_meshes as sm

from service.infra.mesh_cache import MeshCache


def test_a_repeated_transfer_is_segmented_once_and_answers_the_same(make_client, segment_calls) -> None:
    calls = segment_calls
    client = make_client()
    stored = client.post(
        "/parts", files={"mesh": ("d.stl", sm.export(sm.dumbbell(), "stl"))}, data={"name": "dumbbell"}
    )
    assert stored.status_code == 201, stored.text
    capsule = sm.export(sm.capsule(), "stl")
    fields = {"gripper": "franka"}
    first = client.post("/transfer", files={"mesh": ("c.stl", capsule)}, data=fields)
    second = client.post("/transfer", files={"mesh": ("c.stl", capsule)}, data=fields)
    segmented = client.post("/segment", files={"mesh": ("c.stl", capsule)})
    assert first.status_code == second.status_code == segmented.status_code == 200
    assert len(calls) == 2  # the stored dumbbell and the capsule, once each
    a, b = first.json(), second.json()
    assert a["grasps"] and a["grasps"] == b["grasps"]
    assert a["parts"] == b["parts"]
    assert len(segmented.json()["parts"]) == len(a["parts"])


def test_the_cache_off_segments_every_request_with_the_same_answer(make_client, segment_calls) -> None:
    calls = segment_calls
    client = make_client(mesh_cache_faces=0)
    capsule = sm.export(sm.capsule(), "stl")
    first = client.post("/segment", files={"mesh": ("c.stl", capsule)}).json()
    second = client.post("/segment", files={"mesh": ("c.stl", capsule)}).json()
    assert len(calls) == 2 and first == second


def test_the_least_recently_used_mesh_is_dropped_first() -> None:
    meshes = [sm.capsule(height=h) for h in (0.08, 0.10, 0.12)]
    cache = MeshCache(2 * len(meshes[0].faces))  # room for two of them
    for mesh in meshes:
        cache.prepare(mesh, 0)
    cache.prepare(meshes[2], 0)  # kept
    assert (cache.hits, cache.misses) == (1, 3)
    cache.prepare(meshes[0], 0)  # dropped when the third came in
    assert (cache.hits, cache.misses) == (1, 4)
    cache.prepare(meshes[0], 1)  # another seed is another segmentation
    assert cache.misses == 5


def test_a_kept_segmentation_cannot_be_changed_by_a_caller() -> None:
    prepared = MeshCache(10_000).prepare(sm.capsule(), 0)
    with pytest.raises(ValueError, match="read-only"):
        prepared.segmentation.face_labels[0] = 7
    with pytest.raises(ValueError, match="read-only"):
        prepared.segmentation.parts[0].points[0, 0] = 1.0


def test_a_mesh_larger_than_the_cache_is_not_kept() -> None:
    mesh = sm.capsule()
    cache = MeshCache(len(mesh.faces) - 1)
    cache.prepare(mesh, 0)
    cache.prepare(mesh, 0)
    assert (cache.hits, cache.misses) == (0, 2)


def test_concurrent_transfers_of_one_kept_mesh_answer_as_one_alone(make_client) -> None:
    # Two requests share the kept ray caster and collision checker at once.
    import threading

    client = make_client(workers=2, max_queue=2)
    stored = client.post(
        "/parts", files={"mesh": ("d.stl", sm.export(sm.dumbbell(), "stl"))}, data={"name": "dumbbell"}
    )
    assert stored.status_code == 201, stored.text
    capsule = sm.export(sm.capsule(), "stl")
    alone = client.post("/transfer", files={"mesh": ("c.stl", capsule)}).json()
    answers: list[dict] = []
    barrier = threading.Barrier(2)

    def transfer() -> None:
        barrier.wait()
        answers.append(client.post("/transfer", files={"mesh": ("c.stl", capsule)}).json())

    threads = [threading.Thread(target=transfer) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert len(answers) == 2
    for answer in answers:
        assert answer["grasps"] == alone["grasps"]


def _helper_up(timeout_s: float = 120.0) -> None:
    """Wait until the helper process has started and warmed up (it starts on the first large mesh)."""
    import time

    from service.infra.mesh_cache import _HELPER

    deadline = time.monotonic() + timeout_s
    while not _HELPER.try_acquire():
        assert time.monotonic() < deadline, "the helper process did not start"
        time.sleep(0.1)
    _HELPER.release()


def _same_preparation(a, b, mesh) -> None:
    import numpy as np

    from gtp.gripper import get_gripper

    assert np.array_equal(a.segmentation.face_labels, b.segmentation.face_labels)
    for p, q in zip(a.segmentation.parts, b.segmentation.parts, strict=True):
        assert p.points.tobytes() == q.points.tobytes()
        assert p.superquadric.shape.tobytes() == q.superquadric.shape.tobytes()
        assert p.superquadric.scale.tobytes() == q.superquadric.scale.tobytes()
    rng = np.random.default_rng(0)
    poses = np.tile(np.eye(4), (200, 1, 1))
    poses[:, :3, 3] = rng.uniform(mesh.bounds[0] - 0.05, mesh.bounds[1] + 0.05, size=(200, 3))
    gripper = get_gripper()
    widths = np.full(200, 0.04)
    assert np.array_equal(
        a.checker.collides_at_width(gripper, poses, widths),
        b.checker.collides_at_width(gripper, poses, widths),
    )
    up = np.tile([0.0, 0.0, 1.0], (200, 1))
    assert (
        a.caster.first_hits(poses[:, :3, 3], up)[1].tobytes()
        == b.caster.first_hits(poses[:, :3, 3], up)[1].tobytes()
    )
    assert a.body[1] == b.body[1] and a.body[0].tobytes() == b.body[0].tobytes()


def test_a_large_mesh_is_segmented_in_the_helper_process_with_the_same_result() -> None:
    import trimesh

    mesh = sm.dumbbell()
    alone = MeshCache(0).prepare(mesh, 0)  # in-process
    cache = MeshCache(0, helper_faces=len(mesh.faces))  # this mesh counts as large
    first = cache.prepare(mesh, 0)  # starts the helper, and does not wait for it
    assert "checker" not in first._built
    _helper_up()
    helped = cache.prepare(mesh, 0)
    assert "checker" in helped._built  # built here while the helper segmented
    _same_preparation(alone, helped, mesh)
    _same_preparation(alone, first, mesh)
    # Smaller meshes never go to the helper.
    small = trimesh.creation.box(extents=(0.04, 0.05, 0.06))
    assert len(small.faces) < len(mesh.faces)
    assert "checker" not in cache.prepare(small, 0)._built


def test_a_helper_that_dies_loses_nothing_and_is_replaced() -> None:
    import os
    import signal

    from service.infra.mesh_cache import _HELPER

    mesh = sm.dumbbell()
    alone = MeshCache(0).prepare(mesh, 0)
    cache = MeshCache(0, helper_faces=1)
    cache.prepare(mesh, 0)
    _helper_up()
    os.kill(_HELPER.pid, signal.SIGKILL)  # the helper is killed, as by the OOM killer
    after = cache.prepare(mesh, 0)  # prepared in-process instead
    assert "checker" not in after._built
    _same_preparation(alone, after, mesh)
    _helper_up()  # a new helper started
    helped = cache.prepare(mesh, 0)
    assert "checker" in helped._built
    _same_preparation(alone, helped, mesh)


def test_a_script_without_a_main_guard_is_not_run_again_by_the_helper(tmp_path) -> None:
    """The helper is a plain subprocess: an embedding script without `if __name__ == "__main__"` runs once."""
    import subprocess
    import sys
    from pathlib import Path

    marker = tmp_path / "runs.txt"
    script = tmp_path / "embed.py"
    script.write_text(
        "import sys, time\n"
        f"sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
        "import sample_meshes as sm\n"
        "from service.infra.mesh_cache import MeshCache, _HELPER\n"
        f"open({str(marker)!r}, 'a').write('run\\n')\n"
        "cache = MeshCache(0, helper_faces=1)\n"
        "cache.prepare(sm.dumbbell(), 0)\n"
        "while not _HELPER.try_acquire():\n"
        "    time.sleep(0.1)\n"
        "_HELPER.release()\n"
        "assert 'checker' in cache.prepare(sm.dumbbell(), 0)._built\n"
    )
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert marker.read_text() == "run\n"


def test_without_an_interpreter_to_start_the_helper_every_mesh_is_prepared_in_process(monkeypatch) -> None:
    import sys

    from service.infra.helper import Helper

    monkeypatch.setattr(sys, "executable", "/nonexistent/python")
    helper = Helper()
    assert not helper.try_acquire() and not helper.try_acquire()  # no error, and no helper
    assert helper.pid is None


def test_a_request_that_fails_while_the_helper_works_leaves_no_answer_for_the_next(monkeypatch) -> None:
    import service.infra.mesh_cache as mc

    mesh, other = sm.dumbbell(), sm.capsule()
    cache = MeshCache(0, helper_faces=1)
    cache.prepare(mesh, 0)
    _helper_up()

    def broken(_mesh):
        raise MemoryError("no room for the ray caster")

    with monkeypatch.context() as patch:
        patch.setattr(mc, "RayCaster", broken)
        with pytest.raises(MemoryError):
            cache.prepare(mesh, 0)  # the helper was sent the dumbbell, and is never asked for its answer
    _helper_up()
    _same_preparation(
        MeshCache(0).prepare(other, 0), cache.prepare(other, 0), other
    )  # the capsule's, not the dumbbell's
