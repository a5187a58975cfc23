"""Export of an object's stored grasps: the v2 JSON, or an HDF5 file in the ACRONYM layout.

ACRONYM layout written (the public ACRONYM grasp files, Eppner et al. 2021, read by acronym_tools):
  grasps/transforms                   (N, 4, 4) float64  mesh_from_gripper poses (gripper frame of API.md)
  grasps/qualities/gtp/robust_quality (N,) float64       gtp's robust quality
  grasps/qualities/gtp/quality        (N,) float64       gtp's antipodal quality
  grasps/part_ids, grasps/ids         (N,) int64         the stored part and grasp of each row
  object/file                         the object's name;  object/scale  1.0 (poses are in metres)
`grasps/qualities/flex/object_in_gripper` is ACRONYM's simulated success label. gtp stores no outcomes
yet, so it is not written: a thresholded robust quality there would read as a measured outcome (and an
importer of ACRONYM files takes it as one). Grasps stored before v2 have no pose and are left out; the
file's root attribute `skipped_without_pose` counts them.
"""

from __future__ import annotations

import io
import json
from typing import Any

import h5py
import numpy as np

from service.errors import NotFound
from service.store import repositories
from service.store.models import ObjectRow
from service.usecases import Service
from service.views import gripper_view, object_view

FORMATS = ("json", "acronym")


def _load(service: Service, object_id: int) -> tuple[ObjectRow, repositories.StoredGrasps, dict[int, int]]:
    with service.db.read() as session:
        row = repositories.get_object(session, object_id)
        if row is None:
            raise NotFound(f"there is no object {object_id}; GET /objects lists the stored ones")
        stored = repositories.object_grasps(session, object_id)
        part_index = {p.id: p.index for p in row.parts}
    return row, stored, part_index


def export_json(service: Service, object_id: int) -> dict[str, Any]:
    """The object and every stored grasp of its parts, v2 fields included (pose null before v2)."""
    row, stored, part_index = _load(service, object_id)
    g = stored.grasps
    grasps = []
    for i in range(len(stored)):
        pose = stored.pose[i]
        grasps.append(
            {
                "id": int(stored.ids[i]),
                "part_id": int(stored.part_ids[i]),
                "part_index": part_index[int(stored.part_ids[i])],
                "pose": pose.tolist() if np.isfinite(pose).all() else None,
                "contacts": g.contacts[i].tolist(),
                "normals": g.normals[i].tolist(),
                "width": float(g.width[i]),
                "quality": float(g.quality[i]),
                "robust_quality": None
                if np.isnan(stored.robust_quality[i])
                else float(stored.robust_quality[i]),
                "gripper": gripper_view(stored.grippers[i]),
            }
        )
    return {"object": object_view(row), "grasps": grasps}


def export_acronym(service: Service, object_id: int) -> bytes:
    """The object's posed grasps as the bytes of an HDF5 file in the ACRONYM layout (module docstring)."""

    row, stored, _ = _load(service, object_id)
    posed = np.isfinite(stored.pose).all(axis=(1, 2))
    buffer = io.BytesIO()
    with h5py.File(buffer, "w") as f:
        f.attrs["producer"] = "gtp"
        f.attrs["skipped_without_pose"] = int((~posed).sum())
        f["object/file"] = row.name
        f["object/scale"] = 1.0
        f["grasps/transforms"] = stored.pose[posed]
        f["grasps/part_ids"] = stored.part_ids[posed]
        f["grasps/ids"] = stored.ids[posed]
        f["grasps/qualities/gtp/robust_quality"] = np.nan_to_num(stored.robust_quality[posed])
        f["grasps/qualities/gtp/quality"] = stored.grasps.quality[posed]
        grippers = sorted({label for label, ok in zip(stored.grippers, posed, strict=True) if ok and label})
        f["grasps"].attrs["gripper"] = json.dumps([gripper_view(label) for label in grippers])
    return buffer.getvalue()
