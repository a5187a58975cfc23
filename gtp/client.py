"""A Python client of a running gtp server (httpx), with typed results.

    from gtp.client import Client
    with Client("http://127.0.0.1:8000", api_key=None) as gtp:
        print(gtp.health())
        result = gtp.transfer("mug.stl", max_grasps=20)
        best = result.grasps[0]          # TransferGrasp: contacts (2, 3), quality, origin, sources

Every error answer (application/problem+json) is raised as `GtpError` with the server's sentence. The
server's warnings on a mesh (units that look like millimetres, a mesh that is not watertight) are kept
in the result's `warnings` and issued as `GtpWarning`s, so a script sees them without looking.
Only this module imports httpx; `import gtp` does not.
"""

from __future__ import annotations

import io
import json
import os
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from gtp.superquadric import Superquadric

MeshInput = str | os.PathLike[str] | bytes


class GtpError(Exception):
    """An error answer of the server: status, title and the detail that says what to change."""

    def __init__(self, status: int, title: str, detail: str, type_: str = "about:blank") -> None:
        super().__init__(f"{status} {title}: {detail}")
        self.status, self.title, self.detail, self.type = status, title, detail, type_


class GtpWarning(UserWarning):
    """A warning the server gave about what was sent (e.g. a mesh in millimetres)."""


# ---- results ------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class Health:
    status: str
    database: str
    objects: int
    parts: int


@dataclass(frozen=True, kw_only=True)
class ObjectInfo:
    id: int
    name: str
    category: str | None
    sha256: str
    n_faces: int
    format: str
    watertight: bool
    created_at: str | None = None


@dataclass(frozen=True, kw_only=True)
class Grasp:
    """One grasp. contacts, normals: (2, 3) float; pose: (4, 4) float or None (servers before v2)."""

    contacts: np.ndarray
    normals: np.ndarray
    width: float
    quality: float
    pose: np.ndarray | None = None
    id: int | None = None


@dataclass(frozen=True, kw_only=True)
class TransferGrasp(Grasp):
    """A grasp of POST /transfer: the query part it holds and, when transferred, its source."""

    query_part: int
    origin: str  # "transferred", "adapted" or "planned"
    source_part_id: int | None
    source_grasp_id: int | None
    fidelity: dict[str, float] | None = None  # turn_deg, shift_m from the source; None when planned


@dataclass(frozen=True, kw_only=True)
class PartInfo:
    """A stored part; `grasps` is filled by Client.part, empty in listings."""

    id: int
    index: int
    superquadric: Superquadric
    n_faces: int
    n_grasps: int
    object_id: int | None = None
    grasps: tuple[Grasp, ...] = ()


@dataclass(frozen=True, kw_only=True)
class ObjectDetail:
    """An object with its parts; `stored_before` is True when an upload found the same bytes stored."""

    object: ObjectInfo
    parts: tuple[PartInfo, ...]
    stored_before: bool = False
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True, kw_only=True)
class Stats:
    attempted: int
    valid: int
    timing_ms: dict[str, float]


@dataclass(frozen=True, kw_only=True)
class SegmentPart:
    index: int
    superquadric: Superquadric
    n_faces: int


@dataclass(frozen=True, kw_only=True)
class Segmentation:
    """parts, and labels: (f,) int the part index of every face of the mesh sent."""

    parts: tuple[SegmentPart, ...]
    labels: np.ndarray
    watertight: bool
    warnings: tuple[str, ...] = ()
    raw: dict[str, Any] = field(repr=False, default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class Plan:
    grasps: tuple[Grasp, ...]
    stats: Stats
    watertight: bool
    warnings: tuple[str, ...] = ()
    raw: dict[str, Any] = field(repr=False, default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class Match:
    part_id: int
    object_id: int
    object_name: str
    distance: float
    size_ratio: float | None = None
    fit_share: float | None = None
    note: str | None = None


@dataclass(frozen=True, kw_only=True)
class TransferPart(SegmentPart):
    matches: tuple[Match, ...]


@dataclass(frozen=True, kw_only=True)
class Transfer:
    """POST /transfer: the query's parts with their matches, and grasps best first."""

    parts: tuple[TransferPart, ...]
    grasps: tuple[TransferGrasp, ...]
    stats: Stats
    watertight: bool
    warnings: tuple[str, ...] = ()
    raw: dict[str, Any] = field(repr=False, default_factory=dict)


# ---- JSON to results ----------------------------------------------------------------------------
def _grasp_fields(data: dict[str, Any]) -> dict[str, Any]:
    pose = data.get("pose")
    return {
        "contacts": np.asarray(data["contacts"], dtype=np.float64).reshape(2, 3),
        "normals": np.asarray(data.get("normals", np.zeros((2, 3))), dtype=np.float64).reshape(2, 3),
        "width": float(data["width"]),
        "quality": float(data["quality"]),
        "pose": None if pose is None else np.asarray(pose, dtype=np.float64).reshape(4, 4),
        "id": data.get("id"),
    }


def _object(data: dict[str, Any]) -> ObjectInfo:
    return ObjectInfo(
        id=int(data["id"]),
        name=str(data["name"]),
        category=data.get("category"),
        sha256=str(data["sha256"]),
        n_faces=int(data["n_faces"]),
        format=str(data["format"]),
        watertight=bool(data["watertight"]),
        created_at=data.get("created_at"),
    )


def _part(data: dict[str, Any]) -> PartInfo:
    return PartInfo(
        id=data["id"],
        index=data["index"],
        superquadric=Superquadric.from_dict(data["superquadric"]),
        n_faces=data["n_faces"],
        n_grasps=data["n_grasps"],
        object_id=data.get("object_id"),
        grasps=tuple(Grasp(**_grasp_fields(g)) for g in data.get("grasps", ())),
    )


def _stats(data: dict[str, Any]) -> Stats:
    return Stats(attempted=data["attempted"], valid=data["valid"], timing_ms=dict(data["timing_ms"]))


def _match(data: dict[str, Any]) -> Match:
    return Match(
        part_id=data["part_id"],
        object_id=data["object_id"],
        object_name=data["object_name"],
        distance=float(data["distance"]),
        size_ratio=data.get("size_ratio"),
        fit_share=data.get("fit_share"),
        note=data.get("note"),
    )


def _transfer(data: dict[str, Any]) -> Transfer:
    parts = tuple(
        TransferPart(
            index=p["index"],
            superquadric=Superquadric.from_dict(p["superquadric"]),
            n_faces=p["n_faces"],
            matches=tuple(_match(m) for m in p["matches"]),
        )
        for p in data["parts"]
    )
    grasps = tuple(
        TransferGrasp(
            **_grasp_fields(g),
            query_part=g["query_part"],
            origin=g["origin"],
            source_part_id=g.get("source_part_id"),
            source_grasp_id=g.get("source_grasp_id"),
            fidelity=g.get("fidelity"),
        )
        for g in data["grasps"]
    )
    return Transfer(
        parts=parts,
        grasps=grasps,
        stats=_stats(data["stats"]),
        watertight=data["watertight"],
        warnings=_warnings(data, stacklevel=4),
        raw=data,
    )


def _warnings(data: dict[str, Any], stacklevel: int = 3) -> tuple[str, ...]:
    """The answer's warnings, each issued as a GtpWarning at the caller of the Client method (stacklevel
    counts from here: 3 when a Client method calls this)."""
    said = tuple(str(w) for w in data.get("warnings") or ())
    for sentence in said:
        warnings.warn(sentence, GtpWarning, stacklevel=stacklevel)
    return said


def _without_none(form: dict[str, Any]) -> dict[str, Any]:
    """The form fields that are set: None means the server's default."""
    return {k: v for k, v in form.items() if v is not None}


# ---- the client ---------------------------------------------------------------------------------
class Client:
    """A gtp server at base_url; api_key is sent as a bearer token (needed for writes when set)."""

    def __init__(
        self,
        base_url: str,
        *,
        api_key: str | None = None,
        timeout: float = 300.0,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
        self.http = httpx.Client(base_url=base_url, headers=headers, timeout=timeout, transport=transport)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def close(self) -> None:
        self.http.close()

    def _call(self, method: str, url: str, **kwargs: Any) -> httpx.Response:
        try:
            response = self.http.request(method, url, **kwargs)
        except httpx.TransportError as error:
            detail = (
                f"no gtp server answered at {self.http.base_url} ({error}); "
                "start one with `gtp serve` or pass the right --url"
            )
            raise GtpError(0, "Unreachable", detail) from error
        if response.status_code >= 400:
            try:
                body = response.json()
            except ValueError:
                body = {}
            raise GtpError(
                response.status_code,
                str(body.get("title", response.reason_phrase)),
                str(body.get("detail", response.text[:200])),
                str(body.get("type", "about:blank")),
            )
        return response

    @staticmethod
    def _mesh(mesh: MeshInput, filename: str | None) -> dict[str, tuple[str, bytes]]:
        if isinstance(mesh, bytes):
            return {"mesh": (filename or "mesh", mesh)}
        path = Path(mesh)
        return {"mesh": (filename or path.name, path.read_bytes())}

    # ---- reads ----------------------------------------------------------------------------------
    def health(self) -> Health:
        return Health(**self._call("GET", "/health").json())

    def objects(self, *, limit: int = 100, after_id: int | None = None) -> list[ObjectInfo]:
        """One page of stored objects, by id, after `after_id`."""
        params: dict[str, Any] = {"limit": limit}
        if after_id is not None:
            params["after_id"] = after_id
        return [_object(o) for o in self._call("GET", "/objects", params=params).json()]

    def iter_objects(self, *, page: int = 100) -> Iterator[ObjectInfo]:
        """Every stored object, following the server's keyset pages."""
        after: int | None = None
        while True:
            batch = self.objects(limit=page, after_id=after)
            yield from batch
            if len(batch) < page:
                return
            after = batch[-1].id

    def object(self, object_id: int) -> ObjectDetail:
        data = self._call("GET", f"/objects/{object_id}").json()
        return ObjectDetail(object=_object(data), parts=tuple(_part(p) for p in data["parts"]))

    def parts(self, *, limit: int = 100, offset: int = 0, category: str | None = None) -> list[PartInfo]:
        params: dict[str, Any] = {"limit": limit, "offset": offset}
        if category is not None:
            params["category"] = category
        return [_part(p) for p in self._call("GET", "/parts", params=params).json()]

    def part(self, part_id: int) -> PartInfo:
        """One stored part with its grasps."""
        return _part(self._call("GET", f"/parts/{part_id}").json())

    def export_grasps(
        self,
        object_id: int,
        format: str = "json",
        *,
        gripper: str | None = None,
        frame_id: str | None = None,
        joint_prefix: str | None = None,
    ) -> Any:
        """GET /objects/{id}/grasps: a stored object's grasps in one of the export formats.

        json: the dict of the v2 export; moveit: the list of moveit_msgs/Grasp dicts (poses in frame_id,
        default object_<id>; joint names prefixed by joint_prefix); graspnet: the (N, 17) float32 array
        of graspnetAPI's GraspGroup (GraspGroup().grasp_group_array); acronym: the HDF5 file's bytes.
        gripper keeps the grasps planned for that hand.
        """
        params = _without_none(
            {"format": format, "gripper": gripper, "frame_id": frame_id, "joint_prefix": joint_prefix}
        )
        response = self._call("GET", f"/objects/{object_id}/grasps", params=params)
        if format == "graspnet":
            return np.load(io.BytesIO(response.content), allow_pickle=False)
        if format == "acronym":
            return response.content
        return response.json()

    # ---- writes ---------------------------------------------------------------------------------
    def upload(
        self,
        mesh: MeshInput,
        name: str,
        *,
        category: str | None = None,
        grasps_per_part: int = 64,
        filename: str | None = None,
        **fields: Any,
    ) -> ObjectDetail:
        """POST /parts: store the mesh; the same bytes again give the stored object, stored_before=True."""
        form = {"name": name, "grasps_per_part": grasps_per_part, **fields}
        if category is not None:
            form["category"] = category
        data = self._call("POST", "/parts", files=self._mesh(mesh, filename), data=form).json()
        return ObjectDetail(
            object=_object(data["object"]),
            parts=tuple(_part(p) for p in data["parts"]),
            stored_before=bool(data.get("stored_before", False)),
            warnings=_warnings(data),
        )

    def delete_object(self, object_id: int) -> None:
        self._call("DELETE", f"/objects/{object_id}")

    # ---- work on a mesh -------------------------------------------------------------------------
    def segment(self, mesh: MeshInput, *, filename: str | None = None) -> Segmentation:
        data = self._call("POST", "/segment", files=self._mesh(mesh, filename)).json()
        parts = tuple(
            SegmentPart(
                index=p["index"], superquadric=Superquadric.from_dict(p["superquadric"]), n_faces=p["n_faces"]
            )
            for p in data["parts"]
        )
        labels = np.asarray(data["labels"], dtype=np.int64)
        return Segmentation(
            parts=parts, labels=labels, watertight=data["watertight"], warnings=_warnings(data), raw=data
        )

    def grasps(
        self,
        mesh: MeshInput,
        *,
        n: int = 64,
        gripper: str | None = None,
        gripper_width: float | None = None,
        mu: float = 0.5,
        filename: str | None = None,
        **fields: Any,
    ) -> Plan:
        """POST /grasps: grasps planned directly on the whole mesh for the gripper (a preset name or its
        JSON object; None: the server's default), best first. gripper_width overrides its opening."""
        form = _without_none({"n": n, "gripper": gripper, "gripper_width": gripper_width, "mu": mu, **fields})
        data = self._call("POST", "/grasps", files=self._mesh(mesh, filename), data=form).json()
        grasps = tuple(Grasp(**_grasp_fields(g)) for g in data["grasps"])
        return Plan(
            grasps=grasps,
            stats=_stats(data["stats"]),
            watertight=data["watertight"],
            warnings=_warnings(data),
            raw=data,
        )

    def transfer(
        self,
        mesh: MeshInput,
        *,
        top_k: int = 3,
        max_grasps: int = 100,
        gripper: str | None = None,
        gripper_width: float | None = None,
        mu: float = 0.5,
        exclude_object_ids: Sequence[int] = (),
        method: str = "gtp",
        filename: str | None = None,
        **fields: Any,
    ) -> Transfer:
        """POST /transfer: grasps carried over from the most similar stored parts, posed for the gripper
        (a preset name or its JSON object; None: the server's default)."""
        form: dict[str, Any] = _without_none(
            {
                "top_k": top_k,
                "max_grasps": max_grasps,
                "gripper": gripper,
                "gripper_width": gripper_width,
                "mu": mu,
                "method": method,
                **fields,
            }
        )
        if exclude_object_ids:
            form["exclude_object_id"] = [int(i) for i in exclude_object_ids]
        return _transfer(self._call("POST", "/transfer", files=self._mesh(mesh, filename), data=form).json())

    # ---- hands ----------------------------------------------------------------------------------------

    def grippers(self) -> list[dict[str, Any]]:
        """GET /grippers: the presets and the stored hands, each as the server describes it."""
        return list(self._call("GET", "/grippers").json()["grippers"])

    def add_gripper(self, archive: bytes | str | Path, spec: dict[str, Any]) -> dict[str, Any]:
        """POST /grippers: store a hand from a zip of its URDF and meshes (bytes or a path) and the JSON
        naming its parts (name, base_link, finger_joint, pad_links, open, closed, max_force?); it is then
        usable as gripper=<name>."""
        data = archive if isinstance(archive, bytes) else Path(archive).read_bytes()
        files = {"archive": ("hand.zip", data, "application/zip")}
        answer = self._call("POST", "/grippers", files=files, data={"spec": json.dumps(spec)})
        return dict(answer.json())

    def delete_gripper(self, name: str) -> None:
        """DELETE /grippers/{name}: remove a stored hand (refused while stored grasps use it)."""
        self._call("DELETE", f"/grippers/{name}")
