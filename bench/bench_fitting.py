"""Superquadric fitting: volume IoU with the truth and fit time, per solver.

50 random superquadrics (shape in [0.15, 1], scales in [0.02, 0.1] m, random rotation, translation in
[-0.5, 0.5] m); 1,000 surface points each plus Gaussian noise of 1% of the largest scale. For each solver
of gtp.fitting.fit_superquadric: median and p10 volume IoU of the fitted solid with the truth
(Monte-Carlo, 200k points in a box enclosing both) and median / p90 fit time (each fit timed --repeat
times, its median kept). Target for the default solver "lm": median IoU >= 0.98, median time <= 10 ms.

    .venv/bin/python bench/bench_fitting.py [--cases 50] [--repeat 3]
"""

from __future__ import annotations

import statistics
import time

import _common  # noqa: F401  (first: it imports gtp before numpy)
import numpy as np
from _common import header, load_line, parser, table, verdict
from scipy.spatial.transform import Rotation

from gtp.fitting import fit_superquadric
from gtp.superquadric import Superquadric

SOLVERS = ("lm", "least_squares", "lbfgsb")
SEED = 20240601
N_POINTS = 1000
NOISE = 0.01
IOU_POINTS = 200_000


def random_superquadric(rng: np.random.Generator) -> Superquadric:
    return Superquadric(
        shape=rng.uniform(0.15, 1.0, size=2),
        scale=rng.uniform(0.02, 0.1, size=3),
        rotation=Rotation.random(random_state=rng).as_matrix(),
        translation=rng.uniform(-0.5, 0.5, size=3),
    )


def world_box(sq: Superquadric) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box enclosing the solid (the rotated box of its scales)."""
    half = np.abs(sq.rotation) @ sq.scale
    return sq.translation - half, sq.translation + half


def volume_iou(a: Superquadric, b: Superquadric, rng: np.random.Generator) -> float:
    lo_a, hi_a = world_box(a)
    lo_b, hi_b = world_box(b)
    lo, hi = np.minimum(lo_a, lo_b), np.maximum(hi_a, hi_b)
    points = rng.uniform(lo, hi, size=(IOU_POINTS, 3))
    in_a, in_b = a.contains(points), b.contains(points)
    union = np.count_nonzero(in_a | in_b)
    return float(np.count_nonzero(in_a & in_b) / union) if union else 0.0


def make_cases(n: int) -> list[tuple[Superquadric, np.ndarray]]:
    rng = np.random.default_rng(SEED)
    cases = []
    for _ in range(n):
        sq = random_superquadric(rng)
        points = sq.sample_surface(N_POINTS, rng)
        points = points + rng.normal(0.0, NOISE * sq.scale.max(), size=points.shape)
        cases.append((sq, points))
    return cases


def main() -> int:
    p = parser(__doc__)
    p.add_argument("--cases", type=int, default=50)
    p.add_argument("--repeat", type=int, default=3, help="timings per fit; the median is kept")
    args = p.parse_args()
    header(f"fitting: {args.cases} random superquadrics, {N_POINTS} points, {NOISE:.0%} noise")
    cases = make_cases(args.cases)
    fit_superquadric(cases[0][1])  # warm-up (imports, caches)

    rows, summary = [], {}
    for solver in SOLVERS:
        ious, times, failed = [], [], 0
        iou_rng = np.random.default_rng(SEED + 1)
        for truth, points in cases:
            runs = []
            for _ in range(args.repeat):
                start = time.perf_counter()
                result = fit_superquadric(points, solver=solver)
                runs.append((time.perf_counter() - start) * 1e3)
            times.append(statistics.median(runs))
            if not result.converged or result.superquadric is None:
                failed += 1
                ious.append(0.0)
            else:
                ious.append(volume_iou(truth, result.superquadric, iou_rng))
        med_iou, p10_iou = float(np.median(ious)), float(np.percentile(ious, 10))
        med_t, p90_t = float(np.median(times)), float(np.percentile(times, 90))
        summary[solver] = (med_iou, med_t)
        rows.append(
            [
                solver,
                f"{med_iou:.4f}",
                f"{p10_iou:.4f}",
                f"{min(ious):.4f}",
                f"{med_t:.2f}",
                f"{p90_t:.2f}",
                str(failed),
            ]
        )
    print()
    table(rows, ["solver", "IoU median", "IoU p10", "IoU min", "ms median", "ms p90", "failed"])
    print()
    med_iou, med_t = summary["lm"]
    print(
        f"target (lm): median IoU {med_iou:.4f} >= 0.98 {verdict(med_iou, 0.98, at_most=False)}; "
        f"median time {med_t:.2f} ms <= 10 ms {verdict(med_t, 10.0, at_most=True)}"
    )
    print(load_line("load at end"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
