"""Transfer onto scan-like meshes: holes punched, noise added, bottoms left open.

A database is grown from the demo catalog and the shared real meshes, as `gtp demo` / `gtp ingest`
would store them. Each of those objects is then turned into a scan-like copy (deterministic, seeded)
and queried against the database with its own original left out. Printed per query and pooled:
P(valid) of carried-over grasps, the share that stayed faithful (when the code reports it), grasps
returned, planned top-ups, and transfer time. The scan generator below was written for this bench;
no constant of segmentation, ranking or landing was chosen on its output.

    .venv/bin/python bench/bench_scans.py [--meshes DIR] [--limit N]
"""

from __future__ import annotations

import statistics
import tempfile
import time

import _common  # noqa: F401  (first: it imports gtp before numpy)
import numpy as np
import trimesh
from _common import header, load_mesh, meshes_present, parser, skip, table

# Scan model: Gaussian noise along the vertex normals (relative to the bounding diagonal), holes of
# this relative radius around random surface points, and the lowest slice along z cut away (open).
NOISE = 0.002
HOLES = 4
HOLE_RADIUS = 0.04
OPEN_BOTTOM = 0.03


def scan_like(mesh: trimesh.Trimesh, seed: int) -> trimesh.Trimesh:
    """A copy of the mesh with noise, holes and an open bottom: what a depth rig gives back."""
    rng = np.random.default_rng(seed)
    diagonal = float(np.linalg.norm(mesh.extents))
    vertices = (
        mesh.vertices + rng.normal(0.0, NOISE * diagonal, (len(mesh.vertices), 1)) * mesh.vertex_normals
    )
    centres = mesh.triangles_center
    keep = centres[:, 2] > mesh.bounds[0, 2] + OPEN_BOTTOM * mesh.extents[2]
    for point in trimesh.sample.sample_surface(mesh, HOLES, seed=int(rng.integers(2**31)))[0]:
        keep &= np.linalg.norm(centres - point, axis=1) > HOLE_RADIUS * diagonal
    return trimesh.Trimesh(vertices, mesh.faces[keep], process=False)


def objects(meshes, limit):
    from gtp.catalog import demo_catalog

    found = [(o.name, o.category, o.mesh) for o in demo_catalog()]
    if meshes_present(meshes):
        for path in sorted(meshes.glob("*.ply")):
            found.append((path.stem, path.stem.split("_", 1)[1], load_mesh(path)))
    else:
        skip("the real meshes", meshes)
    return found[:limit] if limit else found


def main() -> int:
    args_parser = parser(__doc__)
    args_parser.add_argument("--limit", type=int, default=0, help="only the first N objects")
    args = args_parser.parse_args()
    header("transfer onto scan-like meshes")
    from gtp.pipeline import TransferRequest
    from service.app.transfers import transfer_mesh
    from service.app.usecases import Service, export_ply, read_mesh, store_object
    from service.settings import Settings
    from service.store.migrate import upgrade

    url = f"sqlite:///{tempfile.mkdtemp()}/scans.db"
    upgrade(url)
    service = Service.from_settings(Settings(database_url=url))
    ids = {}
    for name, category, mesh in objects(args.meshes, args.limit):
        data = export_ply(mesh)
        stored = store_object(
            service, data, read_mesh(service, data, "ply"), name=name, category=category,
            grasps_per_part=64, gripper_width=0.085, mu=0.5,
        )  # fmt: skip
        ids[name] = (stored.row.id, mesh)
    rows, pooled = [], np.zeros(5)
    times = []
    for seed, (name, (object_id, mesh)) in enumerate(ids.items()):
        scan = read_mesh(service, export_ply(scan_like(mesh, seed)), "ply").mesh
        start = time.perf_counter()
        outcome = transfer_mesh(service, scan, TransferRequest(exclude_object_ids=frozenset([object_id])))
        ms = (time.perf_counter() - start) * 1e3
        times.append(ms)
        faithful = getattr(outcome, "faithful", None)
        planned = int((~outcome.transferred).sum())
        pooled += [outcome.attempted, outcome.valid, faithful or 0, len(outcome.grasps), planned]
        p_valid = outcome.valid / outcome.attempted if outcome.attempted else float("nan")
        shown_faithful = "-" if faithful is None else f"{faithful / max(outcome.attempted, 1):.3f}"
        rows.append(
            [name, str(len(scan.faces)), str(outcome.attempted), f"{p_valid:.3f}", shown_faithful,
             str(len(outcome.grasps)), str(planned), f"{ms:.0f}"]
        )  # fmt: skip
    table(
        rows, ["query (scan-like)", "faces", "attempted", "P(valid)", "faithful", "returned", "planned", "ms"]
    )
    attempted, valid, faithful, returned, planned = pooled
    print(
        f"pooled: P(valid) {valid / attempted:.3f}, faithful share {faithful / attempted:.3f} "
        f"(0 where the code does not report it), grasps returned per query {returned / len(rows):.1f} "
        f"(min {min(int(r[5]) for r in rows)}), planned {int(planned)}, "
        f"transfer time per query median {statistics.median(times):.0f} ms, max {max(times):.0f} ms"
    )
    service.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
