"""How much an object's segmentation depends on the seed: the same mesh cut at --seeds seeds.

Per mesh (the demo catalog's generated objects, then every shared mesh as the service cleans it):
the parts count at each seed (min / median / max), the agreement of the seeds' cuts with each other
(the area-weighted mean per-part IoU of one seed's parts matched to the next seed's, both ways, over
consecutive seeds: 1.0 when every seed cuts the mesh the same way) and, for the labelled real meshes,
the IoU against the truth (mean and range over the seeds). A stored object is cut at one seed, so a
low agreement means the parts a query meets depend on the draw.

    .venv/bin/python bench/bench_stability.py [--meshes DIR] [--seeds 8]
"""

from __future__ import annotations

import statistics
from pathlib import Path

import _common  # noqa: F401  (first: it imports gtp before numpy)
import numpy as np
from _common import header, load_line, meshes_present, parser, skip, table

from gtp.catalog import demo_catalog
from gtp.meshfile import load_mesh
from gtp.segmentation import score_segmentation, segment_mesh


def _agreement(a: np.ndarray, b: np.ndarray, areas: np.ndarray) -> float:
    """Area-weighted mean per-part IoU of two cuts of one mesh, each matched to the other, averaged."""
    return (score_segmentation(a, b, areas)[0] + score_segmentation(b, a, areas)[0]) / 2


def _row(name: str, mesh, seeds: int, truth: np.ndarray | None) -> tuple[list[str], float, int]:
    labels = [segment_mesh(mesh, seed=s).face_labels for s in range(seeds)]
    areas = np.asarray(mesh.area_faces)
    counts = [int(lab.max()) + 1 for lab in labels]
    agree = statistics.fmean(_agreement(labels[i], labels[i + 1], areas) for i in range(seeds - 1))
    truth_cell = "-"
    if truth is not None and len(truth) == len(areas):
        scores = [score_segmentation(lab, truth, areas)[0] for lab in labels]
        truth_cell = f"{statistics.fmean(scores):.2f} ({min(scores):.2f}-{max(scores):.2f})"
    spread = f"{min(counts)} / {statistics.median(counts):g} / {max(counts)}"
    return [name, spread, f"{agree:.2f}", truth_cell], agree, max(counts) - min(counts)


def _truth(folder: Path, name: str) -> np.ndarray | None:
    path = folder / "parts" / f"{name}.face_labels.npy"
    return np.load(path) if path.exists() else None


def main() -> None:
    p = parser(__doc__)
    p.add_argument("--seeds", type=int, default=8, help="seeds 0 .. K-1 per mesh")
    args = p.parse_args()
    header(f"bench_stability: each mesh segmented at seeds 0 to {args.seeds - 1}")
    head = ["mesh", "parts min / median / max", "seed-to-seed agreement", "IoU vs truth (range)"]
    rows, agreements, swings = [], [], []
    for item in demo_catalog():
        row, agree, swing = _row(f"catalog {item.name}", item.mesh, args.seeds, None)
        rows.append(row)
        agreements.append(agree)
        swings.append(swing)
    if meshes_present(args.meshes):
        for path in sorted(args.meshes.glob("*.ply")):
            loaded = load_mesh(path.read_bytes(), "ply", max_faces=10**6)
            # Truth is labelled on the uploaded faces; cleaning keeps their order, so index it by them.
            truth = _truth(args.meshes, path.stem)
            truth = None if truth is None else truth[loaded.input_faces]
            row, agree, swing = _row(path.stem, loaded.mesh, args.seeds, truth)
            rows.append(row)
            agreements.append(agree)
            swings.append(swing)
    else:
        skip("the shared meshes", args.meshes)
    table(rows, head)
    print(
        f"mean seed-to-seed agreement {statistics.fmean(agreements):.2f} over {len(rows)} meshes; "
        f"{sum(s >= 3 for s in swings)} of them change their parts count by 3 or more between seeds"
    )
    print(load_line("load at end"))


if __name__ == "__main__":
    main()
