"""The objects of an evaluation: the demo catalog, or a folder of meshes with its manifest and labels."""

from __future__ import annotations

import csv
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from gtp.catalog import demo_catalog
from gtp.meshfile import SUPPORTED_FORMATS
from service.app.usecases import export_ply
from service.evaluation.split import CATALOG, set_of


@dataclass
class EvalObject:
    """An object of the evaluation: its name, category, bytes as uploaded and optional face labels.

    subset : CATALOG, DEVELOPMENT or HELD_OUT (service.evaluation.split), None outside the split
    """

    name: str
    category: str | None
    data: bytes
    file_format: str
    subset: str | None = None
    face_labels: np.ndarray | None = None
    labelled_mesh: trimesh.Trimesh | None = None  # the mesh the labels index (faces as in the file)


def catalog_objects(names: Iterable[str] | None = None) -> list[EvalObject]:
    """The demo catalog as uploads (binary PLY), with their ground-truth part labels."""
    wanted = set(names) if names else None
    return [
        EvalObject(
            item.name,
            item.category,
            export_ply(item.mesh),
            "ply",
            CATALOG,
            item.face_labels,
            item.mesh,
        )
        for item in demo_catalog()
        if wanted is None or item.name in wanted
    ]


def read_manifest(folder: Path) -> dict[str, str]:
    """Category by mesh name from the folder's MANIFEST.tsv; empty when there is none."""
    manifest = folder / "MANIFEST.tsv"
    if not manifest.exists():
        return {}
    with manifest.open(newline="") as handle:
        return {row["name"]: row["category"] for row in csv.DictReader(handle, delimiter="\t")}


def folder_objects(folder: Path, names: Iterable[str] | None = None) -> list[EvalObject]:
    """Every mesh file in a folder, sorted by name; categories from MANIFEST.tsv, labels from parts/.

    A mesh named in the committed split is tagged with its set; any other mesh has subset None.
    """
    categories = read_manifest(folder)
    wanted = set(names) if names else None
    objects = []
    for path in sorted(folder.iterdir()):
        if path.suffix.lower()[1:] not in SUPPORTED_FORMATS or (
            wanted is not None and path.stem not in wanted
        ):
            continue
        labels_path = folder / "parts" / f"{path.stem}.face_labels.npy"
        labels = labelled = None
        if labels_path.exists():
            labels = np.load(labels_path)
            loaded = trimesh.load(path, force="mesh", process=False)
            labelled = loaded if isinstance(loaded, trimesh.Trimesh) else None
        objects.append(
            EvalObject(
                path.stem,
                categories.get(path.stem),
                path.read_bytes(),
                path.suffix[1:].lower(),
                set_of(path.stem),
                labels,
                labelled,
            )
        )
    return objects
