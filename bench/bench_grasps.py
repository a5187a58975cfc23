"""Direct antipodal grasp planning: time for 100 valid grasps, how many came back, their quality.

gtp.grasps.plan_grasps(mesh, 100, rng=np.random.default_rng(seed)) over --seeds seeds on
wt_nut_screwdriver.ply (16,180 faces; target <= 0.2 s median) and, for information, wt_hammer.ply
(115,814 faces). Without the shared meshes a generated catalog object is used. The "ms" columns time
calls on a warm mesh (after one warm-up call); "cold ms" times the first call on a new mesh object,
so the Embree scene and trimesh's per-mesh caches are built inside it.

    .venv/bin/python bench/bench_grasps.py [--meshes DIR] [--seeds 7]
"""

from __future__ import annotations

import statistics
import time

import _common  # noqa: F401  (first: it imports gtp before numpy)
import numpy as np
from _common import header, load_line, load_mesh, meshes_present, parser, skip, table, verdict

from gtp.grasps import plan_grasps

N_GRASPS = 100
TARGET_MESH = "wt_nut_screwdriver"
INFO_MESH = "wt_hammer"
FALLBACK = "screwdriver"


def fresh(mesh):
    """The same mesh as a new object: no trimesh caches, no Embree scene built yet."""
    import trimesh

    return trimesh.Trimesh(np.array(mesh.vertices), np.array(mesh.faces), process=False)


def bench(name: str, mesh, seeds: int) -> tuple[list[str], float]:
    # Cold: a new mesh object per run, so the Embree scene and trimesh's caches are built inside the call.
    cold = []
    for seed in range(3):
        copy = fresh(mesh)
        start = time.perf_counter()
        plan_grasps(copy, N_GRASPS, rng=np.random.default_rng(seed))
        cold.append(time.perf_counter() - start)
    plan_grasps(mesh, N_GRASPS, rng=np.random.default_rng(12345))  # warm-up
    totals, valid, attempted, quality = [], [], [], []
    for seed in range(seeds):
        start = time.perf_counter()
        result = plan_grasps(mesh, N_GRASPS, rng=np.random.default_rng(seed))
        totals.append(time.perf_counter() - start)
        valid.append(len(result.grasps))
        attempted.append(result.attempted)
        quality.append(float(np.mean(result.grasps.quality)) if len(result.grasps) else 0.0)
    med = statistics.median(totals)
    row = [
        name,
        str(len(mesh.faces)),
        f"{med * 1e3:.1f}",
        f"{min(totals) * 1e3:.1f}",
        f"{max(totals) * 1e3:.1f}",
        f"{statistics.median(cold) * 1e3:.1f}",
        f"{min(valid)}-{max(valid)}",
        f"{statistics.median(attempted):.0f}",
        f"{np.mean(quality):.3f}",
    ]
    return row, med


def main() -> int:
    p = parser(__doc__)
    p.add_argument("--seeds", type=int, default=7)
    args = p.parse_args()
    header(f"grasp planning: plan_grasps(mesh, {N_GRASPS}) over seeds 0..{args.seeds - 1}")
    rows, target_med = [], None
    if meshes_present(args.meshes) and (args.meshes / f"{TARGET_MESH}.ply").exists():
        for name in (TARGET_MESH, INFO_MESH):
            path = args.meshes / f"{name}.ply"
            if not path.exists():
                skip(name, args.meshes)
                continue
            row, med = bench(name, load_mesh(path), args.seeds)
            rows.append(row)
            if name == TARGET_MESH:
                target_med = med
    else:
        skip("real meshes; using the generated catalog object " + FALLBACK, args.meshes)
        from gtp.catalog import demo_catalog

        obj = next(o for o in demo_catalog() if o.name == FALLBACK)
        row, _ = bench(f"catalog {FALLBACK}", obj.mesh, args.seeds)
        rows.append(row)
    print()
    table(
        rows,
        ["mesh", "faces", "ms median", "ms min", "ms max", "cold ms", "valid", "attempted", "mean quality"],
    )
    print()
    if target_med is not None:
        print(
            f"target ({TARGET_MESH}): median {target_med * 1e3:.1f} ms <= 200 ms "
            f"{verdict(target_med, 0.2, at_most=True)} (warm mesh; cold ms is the median "
            "of 3 first calls on a new mesh object, Embree scene build included)"
        )
    print(load_line("load at end"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
