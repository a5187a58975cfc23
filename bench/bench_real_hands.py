"""gtp's POST /grasps answers checked against the real hands by bench/check_real_hands.py.

For each preset and each mesh (the vendored real meshes of examples/meshes, a 71 mm sphere and a
60 x 120 mm cylinder) this asks the service for n grasps, writes the checker's input JSON (pose, contacts,
width of every grasp) and runs the checker, which builds the hands from their upstream descriptions with
no gtp code. It prints, per hand and mesh, the grasps returned and the time, then the checker's table.

    .venv/bin/python bench/bench_real_hands.py [--n 32] [--out /tmp/real_hands] [--meshes DIR]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _common  # noqa: F401  (gtp before numpy)
import trimesh

ROOT = Path(__file__).resolve().parents[1]


def _shapes(out: Path) -> dict[str, Path]:
    sphere = trimesh.creation.icosphere(4, 0.0355)
    cylinder = trimesh.creation.cylinder(0.03, 0.12, sections=96)
    paths = {}
    for name, mesh in (("sphere_71mm", sphere), ("cylinder_60x120mm", cylinder)):
        path = out / f"{name}.stl"
        mesh.export(path)
        paths[name] = path
    return paths


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=32)
    parser.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "real_hands")
    parser.add_argument("--meshes", type=Path, default=ROOT / "examples" / "meshes")
    parser.add_argument("--grippers", nargs="+", default=["robotiq-2f85", "franka"])
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    from fastapi.testclient import TestClient

    from service.api.application import create_app
    from service.settings import Settings

    settings = Settings(database_url=f"sqlite:///{args.out / 'bench.db'}")
    client = TestClient(create_app(settings))
    meshes = {p.stem: p for p in sorted(args.meshes.glob("*.ply"))} | _shapes(args.out)
    written = []
    print(f"{'gripper':14} {'mesh':22} {'grasps':>6} {'seconds':>8}")
    for gripper in args.grippers:
        for name, path in meshes.items():
            start = time.perf_counter()
            response = client.post(
                "/grasps",
                files={"mesh": (path.name, path.read_bytes())},
                data={"n": str(args.n), "gripper": gripper},
            )
            seconds = time.perf_counter() - start
            response.raise_for_status()
            grasps = response.json()["grasps"]
            print(f"{gripper:14} {name:22} {len(grasps):6d} {seconds:8.2f}", flush=True)
            record = {
                "gripper": gripper,
                "mesh": str(path.resolve()),
                "grasps": [
                    {"pose": g["pose"], "contacts": g["contacts"], "width": g["width"]} for g in grasps
                ],
            }
            target = args.out / f"{gripper}_{name}.json"
            target.write_text(json.dumps(record))
            written.append(str(target))
    checker = [sys.executable, str(ROOT / "bench" / "check_real_hands.py"), *written]
    checker += ["--json", str(args.out / "checked.json"), "--quiet"]
    subprocess.run(checker, check=True)


if __name__ == "__main__":
    main()
