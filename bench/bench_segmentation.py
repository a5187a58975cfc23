"""Split-merge segmentation: per-part IoU of face labels against the truth, and time.

(a) the generated composites of gtp.catalog.demo_catalog(): per-object mean per-part IoU and parts
    count, and the mean over lightbulb, screwdriver, bottle and mug (target >= 0.7);
(b) the 10 labelled real meshes (DIR/<name>.ply, DIR/parts/<name>.face_labels.npy): per-object IoU, mean;
(c) segmentation time of wt_nut_screwdriver.ply (16,180 faces), median of --repeat runs (target <= 0.4 s,
    issue 13), and with --time-all of every shared mesh;
(d) the sweep behind the defaults: levels k in (1, 2, 3) and the study's settings
    (split_positions=1, merge_rule="volume") against the defaults; mean IoU on composites and real meshes.

    .venv/bin/python bench/bench_segmentation.py [--meshes DIR] [--quick] [--repeat 5] [--time-all]
"""

from __future__ import annotations

import dataclasses
import statistics
import time
from pathlib import Path

import _common  # noqa: F401  (first: it imports gtp before numpy)
import numpy as np
from _common import header, load_line, load_mesh, meshes_present, parser, skip, table, verdict

from gtp.catalog import demo_catalog
from gtp.segmentation import SegmentParams, score_segmentation, segment_mesh

TARGET_COMPOSITES = ("lightbulb", "screwdriver", "bottle", "mug")
TIMED_MESH = "wt_nut_screwdriver"
SEED = 0


def labelled_meshes(folder: Path) -> list[tuple[str, object, np.ndarray]]:
    out = []
    for labels_path in sorted((folder / "parts").glob("*.face_labels.npy")):
        name = labels_path.name.removesuffix(".face_labels.npy")
        mesh_path = folder / f"{name}.ply"
        if mesh_path.exists():
            out.append((name, load_mesh(mesh_path), np.load(labels_path)))
    return out


def score_all(objects, params: SegmentParams) -> list[tuple[str, int, int, int, float, float]]:
    """(name, faces, true parts, predicted parts, mean IoU, seconds) per object."""
    rows = []
    for name, mesh, truth in objects:
        start = time.perf_counter()
        seg = segment_mesh(mesh, seed=SEED, params=params)
        seconds = time.perf_counter() - start
        iou, _ = score_segmentation(seg.face_labels, truth)
        rows.append((name, len(mesh.faces), len(np.unique(truth)), len(seg.parts), iou, seconds))
    return rows


def time_segmentation(mesh, repeat: int) -> list[float]:
    """Seconds of each of `repeat` runs of segment_mesh, after one warm-up run."""
    segment_mesh(mesh, seed=SEED)
    runs = []
    for _ in range(repeat):
        start = time.perf_counter()
        segment_mesh(mesh, seed=SEED)
        runs.append(time.perf_counter() - start)
    return runs


def summary(runs: list[float]) -> tuple[float, float, float]:
    return statistics.median(runs), min(runs), max(runs)


def print_scores(rows) -> None:
    table(
        [[n, str(f), str(t), str(p), f"{iou:.3f}", f"{s:.2f}"] for n, f, t, p, iou, s in rows],
        ["object", "faces", "true parts", "parts", "IoU", "s"],
    )


def composite_means(rows) -> tuple[float, float]:
    """(mean IoU over the four target composites, mean over all composites)."""
    four = [r[4] for r in rows if r[0] in TARGET_COMPOSITES]
    return float(np.mean(four)), float(np.mean([r[4] for r in rows]))


def main() -> int:
    p = parser(__doc__)
    p.add_argument("--quick", action="store_true", help="skip the parameter sweep (d)")
    p.add_argument("--repeat", type=int, default=5, help="timed runs per mesh in (c)")
    p.add_argument(
        "--time-all", action="store_true", help="(c) times every shared mesh, not only the timed one"
    )
    args = p.parse_args()
    header("segmentation (split-merge), seed 0, default SegmentParams")
    defaults = SegmentParams()
    print(
        f"defaults: levels={defaults.levels} neighbours={defaults.neighbours} "
        f"split_positions={defaults.split_positions} merge_rule={defaults.merge_rule} "
        f"max_depth={defaults.max_depth} n_samples={defaults.n_samples}"
    )

    composites = [(o.name, o.mesh, o.face_labels) for o in demo_catalog()]
    have_meshes = meshes_present(args.meshes)
    real = labelled_meshes(args.meshes) if have_meshes else []

    print("\n(a) generated composites")
    comp_rows = score_all(composites, defaults)
    print_scores(comp_rows)
    four, all_comp = composite_means(comp_rows)
    print(
        f"mean IoU over {', '.join(TARGET_COMPOSITES)}: {four:.3f} (target >= 0.7 "
        f"{verdict(four, 0.7, at_most=False)}); over all {len(comp_rows)} composites: {all_comp:.3f}"
    )

    print("\n(b) labelled real meshes")
    if real:
        real_rows = score_all(real, defaults)
        print_scores(real_rows)
        print(f"mean IoU over {len(real_rows)} real meshes: {np.mean([r[4] for r in real_rows]):.3f}")
    else:
        skip("real-mesh IoU", args.meshes)

    print(f"\n(c) segmentation time, median of {args.repeat} runs after one warm-up")
    timed_path = args.meshes / f"{TIMED_MESH}.ply"
    if timed_path.exists():
        paths = sorted(args.meshes.glob("*.ply")) if args.time_all else [timed_path]
        rows, timed = [], {}
        for path in paths:
            mesh = load_mesh(path)
            timed[path.stem] = runs = time_segmentation(mesh, args.repeat)
            rows.append([path.stem, str(len(mesh.faces)), *(f"{v:.3f}" for v in summary(runs))])
        table(rows, ["mesh", "faces", "median s", "min s", "max s"])
        med = statistics.median(timed[TIMED_MESH])
        print(f"{TIMED_MESH}: median {med:.3f} s; target <= 0.4 s {verdict(med, 0.4, at_most=True)}")
        if args.time_all:
            total = sum(map(statistics.median, timed.values()))
            print(f"sum of medians over {len(paths)} meshes: {total:.2f} s")
        print(load_line("load after timing"))
    else:
        skip("segmentation time", args.meshes)

    if args.quick:
        print("\n(d) sweep skipped (--quick)")
    else:
        print("\n(d) sweep: mean IoU per setting")
        settings = [
            ("defaults", defaults),
            *[
                (f"levels={k}", dataclasses.replace(defaults, levels=k))
                for k in (1, 2, 3)
                if k != defaults.levels
            ],
            (
                "study: split_positions=1, merge_rule=volume",
                dataclasses.replace(defaults, split_positions=1, merge_rule="volume"),
            ),
        ]
        rows = []
        for label, params in settings:
            c_rows = comp_rows if params == defaults else score_all(composites, params)
            c_four, c_all = composite_means(c_rows)
            c_parts = np.mean([r[3] for r in c_rows])
            if real:
                r_rows = real_rows if params == defaults else score_all(real, params)
                r_mean, r_parts = (
                    f"{np.mean([r[4] for r in r_rows]):.3f}",
                    f"{np.mean([r[3] for r in r_rows]):.1f}",
                )
            else:
                r_mean = r_parts = "skipped"
            rows.append(
                [
                    label,
                    f"{params.levels}",
                    f"{c_four:.3f}",
                    f"{c_all:.3f}",
                    f"{c_parts:.1f}",
                    r_mean,
                    r_parts,
                ]
            )
        table(
            rows,
            ["setting", "k", "IoU 4 composites", "IoU all composites", "parts", "IoU real", "parts real"],
        )
        if not real:
            skip("real-mesh columns of the sweep", args.meshes)
    print(load_line("load at end"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
