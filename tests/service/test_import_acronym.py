"""POST /objects/{id}/grasps keeps what the real hand can take: ACRONYM's labelled Franka Hand poses, every
one collision-free for the open hand (that is how ACRONYM sampled them), imported onto its example object.

The data is CC BY-NC and is read from ../shared/acronym beside the repository (skipped where absent)."""

from __future__ import annotations

import io
from pathlib import Path

import h5py
import numpy as np
import pytest
import trimesh

ACRONYM = Path(__file__).resolve().parents[2].parent / "shared" / "acronym"
FLEX = "grasps/qualities/flex/object_in_gripper"


def _table() -> tuple[trimesh.Trimesh, np.ndarray, np.ndarray]:
    files = sorted(ACRONYM.glob("*.h5")) if ACRONYM.is_dir() else []
    if not files:
        pytest.skip(f"ACRONYM's example is not in {ACRONYM}")
    with h5py.File(files[0], "r") as f:
        poses, labels = f["grasps/transforms"][()], f[FLEX][()]
        scale = float(f["object/scale"][()])
        name = Path(f["object/file"][()].decode()).name
    mesh = trimesh.load(ACRONYM / name, force="mesh")
    mesh.apply_scale(scale)
    return mesh, poses, labels


def _h5(poses: np.ndarray, labels: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    with h5py.File(buffer, "w") as f:
        f["grasps/transforms"] = poses
        f[FLEX] = labels
        f["gripper/type"] = "panda"
    return buffer.getvalue()


def test_collision_free_acronym_poses_are_kept_with_their_labels(client) -> None:
    mesh, poses, labels = _table()
    ply = trimesh.exchange.ply.export_ply(mesh)
    response = client.post(
        "/parts",
        files={"mesh": ("table.ply", ply)},
        data={"name": "table", "category": "table", "grasps_per_part": "2", "gripper": "franka"},
    )
    assert response.status_code == 201, response.text
    object_id = response.json()["object"]["id"]
    pick = np.arange(0, len(poses), 8)  # 250 of the 2,000, spread over the file
    response = client.post(
        f"/objects/{object_id}/grasps",
        files={"grasps": ("table.h5", _h5(poses[pick], labels[pick]))},
        data={"gripper": "franka", "source": "acronym-flex", "mu": "1"},
    )
    assert response.status_code == 201, response.text
    body = response.json()
    kept = [i for i, g in enumerate(body["grasp_ids"]) if g is not None]
    assert len(kept) >= 0.95 * len(pick)
    assert body["outcomes"] == len(kept)
    # a refusal is a collision or pads that meet nothing, never a grasp the contact model dislikes
    for refusal in body["refused"]:
        assert "collides" in refusal["reason"] or "meet nothing" in refusal["reason"], refusal
    # each kept pose carries its own FleX label as its outcome
    for i in kept[:: max(1, len(kept) // 10)]:
        grasp = client.get(f"/grasps/{body['grasp_ids'][i]}").json()
        assert grasp["outcomes"] == {"trials": 1, "successes": int(labels[pick[i]])}
        assert np.allclose(grasp["pose"], poses[pick[i]], atol=1e-6)
