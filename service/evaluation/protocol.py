"""The leave-one-out protocol of the study's Table 1, run through the code path of POST /transfer.

Every object is stored in a fresh database exactly as POST /parts stores it; each is then queried
against all the others (its own parts excluded) exactly as POST /transfer answers it. With the real
meshes that database is every other mesh, development and held-out alike; each result is labelled
with its object's set so the report can give the sets apart.
"""

from __future__ import annotations

import datetime as dt
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from gtp.grasps import DEFAULT_GRIPPER_WIDTH, DEFAULT_MU, plan_grasps
from gtp.pipeline import TransferRequest
from gtp.segmentation import score_segmentation, segment_mesh
from gtp.similarity import primitive_kind
from service.app.grippers import resolve_gripper
from service.app.transfers import transfer_mesh
from service.app.usecases import LoadedMesh, Service, store_upload
from service.evaluation.loading import EvalObject
from service.evaluation.metrics import ObjectResult, Query, result_of, summaries
from service.evaluation.split import CATALOG, DEVELOPMENT, HELD_OUT
from service.evaluation.views import view_of
from service.settings import Settings
from service.store import repositories
from service.store.migrate import upgrade

ROOT = Path(__file__).resolve().parents[2]
# Object groups the summaries are given for, in report order; "all" pools every object.
GROUPS = (HELD_OUT, DEVELOPMENT, CATALOG, "other", "all")


def commit_id(root: Path = ROOT) -> str:
    """The HEAD commit, with '-dirty' when the tree has uncommitted changes; 'unknown' outside git.

    Changes under docs/ (where reports are written) do not count: they cannot change a figure.
    """
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", ".", ":(exclude)docs", ":(exclude)eval-out"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("-dirty" if dirty else "")


@dataclass(frozen=True)
class Protocol:
    """The settings of one run."""

    methods: tuple[str, ...]
    seed: int = 0
    top_k: int = 3
    grasps_per_part: int = 64
    gripper_width: float = DEFAULT_GRIPPER_WIDTH
    mu: float = DEFAULT_MU


@dataclass
class _Stored:
    """What the store step leaves for the queries."""

    loaded: dict[str, LoadedMesh]
    object_ids: dict[str, int]
    part_ids: dict[str, list[int]]
    categories: dict[int, str | None]  # by stored object id
    kinds: dict[int, str]  # by stored part id
    precomputed: dict[str, list[float]]  # stored grasp qualities by object name
    segmentation: dict[str, dict[str, Any]]


def evaluate(
    objects: list[EvalObject],
    protocol: Protocol,
    *,
    workdir: Path,
    progress: bool = True,
    database_url: str | None = None,
) -> dict[str, Any]:
    """Every figure of the leave-one-out protocol over the objects, as a JSON-ready dict.

    The objects are stored in a fresh SQLite file in workdir, or in the (empty) database at
    database_url when one is given.
    """
    workdir.mkdir(parents=True, exist_ok=True)
    if database_url is None:
        for stale in workdir.glob("eval.db*"):
            stale.unlink()
        database_url = f"sqlite:///{workdir / 'eval.db'}"
    upgrade(database_url)
    commit = commit_id()  # the code as it is when the run starts
    service = Service.from_settings(
        Settings(database_url=database_url, seed=protocol.seed, grasps_per_part=protocol.grasps_per_part)
    )
    started = time.perf_counter()
    steps = len(objects) * (1 + len(protocol.methods))
    bar = tqdm(total=steps, desc="gtp eval", unit="step", disable=not progress, file=sys.stderr)
    views: dict[str, dict[str, Any]] = {}
    try:
        stored = _store_all(service, objects, protocol, bar)
        results = [
            _query(service, obj, method, stored, objects, protocol, bar, views)
            for method in protocol.methods
            for obj in objects
        ]
    finally:
        bar.close()
        service.close()
    groups = _groups(objects)
    return {
        "settings": {**asdict(protocol), "objects": [o.name for o in objects]},
        "commit": commit,
        "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "elapsed_s": time.perf_counter() - started,
        "sets": groups,
        "results": [asdict(r) for r in results],
        "segmentation": stored.segmentation,
        "summary": summaries(results, groups),
        "views": {o.name: views[o.name] for o in objects if o.name in views},
    }


def _groups(objects: list[EvalObject]) -> dict[str, list[str]]:
    """Object names per set that has members, then 'all' when there are several; 'other' holds
    objects outside the committed split."""
    by_set: dict[str, list[str]] = {}
    for obj in objects:
        by_set.setdefault(obj.subset or "other", []).append(obj.name)
    if len(by_set) > 1:
        by_set["all"] = [o.name for o in objects]
    return {group: by_set[group] for group in GROUPS if group in by_set}


def _store_all(service: Service, objects: list[EvalObject], protocol: Protocol, bar: tqdm) -> _Stored:
    """Store every object as POST /parts does; then read back categories, part kinds, stored qualities."""
    stored = _Stored({}, {}, {}, {}, {}, {}, {})
    for obj in objects:
        bar.set_postfix_str(f"store {obj.name}")
        t0 = time.perf_counter()
        done, stored.loaded[obj.name] = store_upload(
            service, obj.data, obj.file_format, name=obj.name, category=obj.category,
            grasps_per_part=protocol.grasps_per_part, gripper_width=protocol.gripper_width, mu=protocol.mu,
        )  # fmt: skip
        row = done.row
        score = {"store_ms": (time.perf_counter() - t0) * 1e3}
        if obj.face_labels is not None and obj.labelled_mesh is not None:
            score.update(_segmentation_score(obj, protocol.seed))
        stored.segmentation[obj.name] = score
        stored.object_ids[obj.name] = row.id
        stored.part_ids[obj.name] = [p.id for p in row.parts]
        stored.categories[row.id] = obj.category
        bar.update(1)
    with service.db.read() as session:
        for obj in objects:
            qualities: list[float] = []
            parts = repositories.get_parts_with_grasps(session, stored.part_ids[obj.name])
            for part_id, part_row in parts.items():
                stored.kinds[part_id] = primitive_kind(repositories.superquadric_of(part_row))
                qualities += repositories.grasps_of(part_row)[0].quality.tolist()
            stored.precomputed[obj.name] = qualities
    return stored


def _query(
    service: Service,
    obj: EvalObject,
    method: str,
    stored: _Stored,
    objects: list[EvalObject],
    protocol: Protocol,
    bar: tqdm,
    views: dict[str, dict[str, Any]],
) -> ObjectResult:
    """One object queried against all the others with one method, and as many grasps planned directly;
    with the viewed method, what the parts-and-grasps figure draws of it goes into views."""
    bar.set_postfix_str(f"{method}: {obj.name}")
    mesh = stored.loaded[obj.name].mesh
    t0 = time.perf_counter()
    request = TransferRequest(
        top_k=protocol.top_k, max_grasps=10**9, gripper=resolve_gripper(None, protocol.gripper_width),
        mu=protocol.mu, exclude_object_ids=frozenset([stored.object_ids[obj.name]]), method=method,
        seed=protocol.seed,
    )  # fmt: skip
    outcome = transfer_mesh(service, mesh, request)
    query_ms = (time.perf_counter() - t0) * 1e3
    if method == _viewed_method(protocol):
        views[obj.name] = view_of(outcome, method, protocol.seed)
    t0 = time.perf_counter()
    direct = plan_grasps(
        mesh,
        max(len(outcome.grasps), 1),
        gripper_width=protocol.gripper_width,
        mu=protocol.mu,
        rng=np.random.default_rng(protocol.seed),
    )
    direct_ms = (time.perf_counter() - t0) * 1e3
    others = {o.category for o in objects if o.name != obj.name}
    query = Query(
        obj.name, obj.category, obj.subset, method, outcome, query_ms, direct_ms,
        direct.grasps.quality, stored.precomputed[obj.name],
        obj.category is not None and obj.category in others,
    )  # fmt: skip
    bar.update(1)
    return result_of(query, stored.categories, stored.kinds)


def _viewed_method(protocol: Protocol) -> str:
    """The method whose grasps the parts-and-grasps figure shows: gtp when run, else the first."""
    return "gtp" if "gtp" in protocol.methods else protocol.methods[0]


def _segmentation_score(obj: EvalObject, seed: int) -> dict[str, Any]:
    """Mean per-part IoU of the segmentation of the labelled mesh against its ground-truth labels."""
    assert obj.labelled_mesh is not None and obj.face_labels is not None
    seg = segment_mesh(obj.labelled_mesh, seed=seed)
    mean, per_part = score_segmentation(seg.face_labels, obj.face_labels)
    return {
        "iou": mean,
        "per_part": per_part.tolist(),
        "n_parts": len(seg.parts),
        "n_true_parts": len(per_part),
    }
