"""What a query mesh costs to prepare, kept for the next request with the same geometry.

A transfer (or /segment) of a mesh first segments it (hundreds of superquadric fits) and builds its ray
and collision structures. Clients often send one mesh several times: with another gripper, task or
top_k, or once to /segment and again to /transfer. The preparation depends only on the mesh's vertices
and faces and the seed, so it is kept in a least-recently-used table keyed by their sha256, bounded by
the faces it holds (memory grows with them; GTP_MESH_CACHE_FACES in docs/deployment.md).
Everything kept is only read afterwards; the segmentation's arrays are made read-only.

A large mesh (helper_faces faces or more) is segmented in a helper process, one per server process,
while the request's own thread builds the ray caster and the collision checker: Embree holds the
interpreter lock while it builds, so only another process can overlap them with segmentation (the
helper also finds the mass properties). The helper segments the same vertices, faces and seed with
the same code, so the segmentation is the one the request would have computed (service.infra.helper). The
helper is started by the first large mesh, which is prepared in-process while it starts, as is a large
mesh that comes while the helper is busy with another; a helper that fails is replaced and the mesh is
segmented in-process.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh

from gtp.poses import CollisionChecker
from gtp.rays import RayCaster
from gtp.segmentation import Segmentation, segment_mesh
from gtp.simulation import mass_properties
from service.infra.helper import Helper, HelperFailed


@dataclass(frozen=True)
class Prepared:
    """A query mesh ready for transfer: its segmentation and, built on first use, its ray caster (an
    Embree BVH), its collision checker (a triangle grid) and its centre of mass and mass
    (gtp.simulation.mass_properties)."""

    segmentation: Segmentation
    mesh: trimesh.Trimesh
    _built: dict[str, object]
    _lock: threading.Lock

    def _get(self, name: str, build: Callable[[trimesh.Trimesh], object]) -> object:
        with self._lock:
            if name not in self._built:
                self._built[name] = build(self.mesh)
            return self._built[name]

    @property
    def caster(self) -> RayCaster:
        caster = self._get("caster", RayCaster)
        assert isinstance(caster, RayCaster)
        return caster

    @property
    def checker(self) -> CollisionChecker:
        checker = self._get("checker", CollisionChecker)
        assert isinstance(checker, CollisionChecker)
        return checker

    @property
    def body(self) -> tuple[np.ndarray, float]:
        body = self._get("body", mass_properties)
        assert isinstance(body, tuple)
        return body


def geometry_key(mesh: trimesh.Trimesh, seed: int) -> str:
    """sha256 of the mesh's vertices and faces (as float64 / int64) and the seed."""
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    digest.update(str(int(seed)).encode())
    return digest.hexdigest()


def _frozen(segmentation: Segmentation) -> Segmentation:
    segmentation.face_labels.flags.writeable = False
    for part in segmentation.parts:
        part.face_indices.flags.writeable = False
        part.points.flags.writeable = False
    return segmentation


_HELPER = Helper()


def _prepare(mesh: trimesh.Trimesh, seed: int, helper_faces: int) -> Prepared:
    """The mesh's Prepared: segmented in the helper while this thread builds the caster and checker when
    the mesh has helper_faces faces or more and the helper is up and idle, else segmented here."""
    if 0 < helper_faces <= len(mesh.faces) and _HELPER.try_acquire():
        try:
            return _prepare_beside(mesh, seed)
        except HelperFailed:
            pass  # prepared here instead: nothing is lost but the time
        finally:
            _HELPER.release()
    return Prepared(_frozen(segment_mesh(mesh, seed=seed)), mesh, {}, threading.Lock())


def _prepare_beside(mesh: trimesh.Trimesh, seed: int) -> Prepared:
    """Prepared with the helper segmenting (and finding the mass properties) while this thread builds
    the Embree scene and the collision checker's grid."""
    _HELPER.send(np.asarray(mesh.vertices), np.asarray(mesh.faces), seed)  # all sent before building
    try:
        caster, checker = RayCaster(mesh), CollisionChecker(mesh)
    except BaseException:
        _HELPER.stop()  # its answer, never read, would be taken for the next task's
        raise
    segmentation, body = _HELPER.answer()
    built = {"caster": caster, "checker": checker, "body": body}
    return Prepared(_frozen(segmentation), mesh, built, threading.Lock())


class MeshCache:
    """Prepared meshes of up to max_faces faces in all, least recently used dropped first; a mesh with
    more faces than that is never kept, and max_faces 0 keeps nothing. A mesh of helper_faces faces or
    more is segmented in the helper process (module docstring); 0 never uses it."""

    def __init__(self, max_faces: int, helper_faces: int = 0):
        self.max_faces = max_faces
        self.helper_faces = helper_faces
        self._entries: OrderedDict[str, Prepared] = OrderedDict()
        self._faces = 0
        self._lock = threading.Lock()
        self.hits = self.misses = 0

    def prepare(self, mesh: trimesh.Trimesh, seed: int) -> Prepared:
        """The mesh's Prepared, from the table when the same geometry and seed were prepared before."""
        keep = 0 < len(mesh.faces) <= self.max_faces
        key = geometry_key(mesh, seed) if keep else ""
        with self._lock:
            found = self._entries.get(key)
            if found is not None:
                self._entries.move_to_end(key)
                self.hits += 1
                return found
            self.misses += 1
        prepared = _prepare(mesh, seed, self.helper_faces)
        if keep:
            with self._lock:
                if key not in self._entries:
                    self._entries[key] = prepared
                    self._faces += len(mesh.faces)
                while self._faces > self.max_faces:
                    _, dropped = self._entries.popitem(last=False)
                    self._faces -= len(dropped.mesh.faces)
        return prepared
