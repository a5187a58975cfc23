"""gtp's judgments against an independent simulator: import, quality, robust quality and physics trials
checked against ACRONYM's FleX labels on its example object (a small table, 2,000 Franka Hand poses, every one
collision-free for the open hand).

The data is read from ../shared/acronym (CC BY-NC 4.0: never copied into the project; skipped when absent).

1. Import through the service: the table's mesh stored with POST /parts (franka), then the HDF5 file as
   ACRONYM ships it given to POST /objects/{id}/grasps (the same code, in-process over HTTP, on a fresh
   SQLite file): poses kept, and the refusals counted by reason.
2. Quality: POST /grasps/evaluate of the 2,000 poses on the same mesh (franka, the object's friction):
   AUC of `quality` and `robust_quality` against FleX's `object_in_gripper`, the share `collision_free`,
   and a calibration table (FleX success rate per robust-quality bin).
3. Physics trials (bench/bench_physics.py's comparison): a stratified subset of --n poses through the MuJoCo
   and PyBullet trials with the object's mass and friction; balanced accuracy, start in collision, CPU ms
   per trial on one process; the per-pose confusion against FleX.

Every figure on the table is in-sample for what was tuned on it (say so where you report them).

    .venv/bin/python bench/bench_judgments.py [--n 400] [--engines mujoco,pybullet] [--skip-trials]
"""

from __future__ import annotations

import io
import json
import sys
import tempfile
import time
import warnings
from collections import Counter
from pathlib import Path

import _common  # noqa: F401  (first: it imports gtp before numpy)
import numpy as np
import trimesh
from _common import REPO, header, load_line, parser, table

warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient`")

DEFAULT_ACRONYM = REPO.parent / "shared" / "acronym"
FLEX = "grasps/qualities/flex/object_in_gripper"


def auc(score: np.ndarray, truth: np.ndarray) -> float:
    """Area under the ROC curve of score for truth (ties count a half): the Mann-Whitney statistic."""
    score, truth = np.asarray(score, dtype=np.float64), np.asarray(truth, dtype=bool)
    order = np.argsort(score, kind="stable")
    ranks = np.empty(len(score))
    sorted_scores = score[order]
    i = 0
    while i < len(score):
        j = i
        while j + 1 < len(score) and sorted_scores[j + 1] == sorted_scores[i]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2 + 1
        i = j + 1
    pos, neg = int(truth.sum()), int((~truth).sum())
    if pos == 0 or neg == 0:
        return float("nan")
    return float((ranks[truth].sum() - pos * (pos + 1) / 2) / (pos * neg))


def calibration(score: np.ndarray, truth: np.ndarray, edges: list[float]) -> list[list[str]]:
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        last = hi == edges[-1]
        inside = (score >= lo) & ((score <= hi) if last else (score < hi))
        n = int(inside.sum())
        rate = f"{truth[inside].mean():.3f}" if n else "-"
        mean = f"{score[inside].mean():.3f}" if n else "-"
        rows.append([f"[{lo:.2f}, {hi:.2f}{']' if last else ')'}", str(n), mean, rate])
    return rows


def load(folder: Path) -> tuple[trimesh.Trimesh, bytes, np.ndarray, np.ndarray, float, float] | None:
    """The table's mesh (metres), the HDF5 file's bytes, (2000, 4, 4) poses, FleX labels, mass, friction."""
    import h5py

    files = sorted(folder.glob("*.h5")) if folder.is_dir() else []
    if not files:
        return None
    data = files[0].read_bytes()
    with h5py.File(io.BytesIO(data), "r") as f:
        poses = f["grasps/transforms"][()]
        labels = f[FLEX][()].astype(bool)
        scale = float(f["object/scale"][()])
        mass, friction = float(f["object/mass"][()]), float(f["object/friction"][()])
        name = Path(f["object/file"][()].decode()).name
    mesh = trimesh.load(folder / name, force="mesh")
    mesh.apply_scale(scale)
    return mesh, data, poses, labels, mass, friction


def bench_service(mesh: trimesh.Trimesh, data: bytes, labels: np.ndarray, mu: float) -> None:
    from fastapi.testclient import TestClient

    from service.api.application import create_app
    from service.app.usecases import Service
    from service.settings import Settings
    from service.store.migrate import upgrade

    with tempfile.TemporaryDirectory() as folder:
        url = f"sqlite:///{folder}/judgments.db"
        upgrade(url)
        service = Service.from_settings(Settings(database_url=url))
        client = TestClient(create_app(service=service))
        ply = trimesh.exchange.ply.export_ply(mesh)
        start = time.perf_counter()
        response = client.post(
            "/parts", files={"mesh": ("table.ply", ply)},
            data={"name": "acronym-table", "category": "table", "grasps_per_part": "4", "gripper": "franka"},
        )  # fmt: skip
        if response.status_code != 201:
            raise SystemExit(f"POST /parts failed: {response.status_code} {response.text}")
        object_id = response.json()["object"]["id"]
        print(f"POST /parts: object {object_id} ({time.perf_counter() - start:.1f} s)")
        start = time.perf_counter()
        response = client.post(
            f"/objects/{object_id}/grasps", files={"grasps": ("table.h5", data)},
            data={"gripper": "franka", "source": "acronym-flex", "mu": f"{mu:g}"},
        )  # fmt: skip
        if response.status_code not in (200, 201):
            raise SystemExit(
                f"POST /objects/{object_id}/grasps: {response.status_code} {response.text[:500]}"
            )
        body = response.json()
        took = time.perf_counter() - start
        ids = body["grasp_ids"]
        kept = np.array([i is not None for i in ids])
        print(
            f"\n-- import: POST /objects/{object_id}/grasps of {len(ids)} poses (franka, mu {mu:g}, "
            f"{took:.1f} s)"
        )
        print(
            f"kept {kept.sum()} of {len(ids)} ({100 * kept.mean():.1f}%); FleX success among kept "
            f"{labels[kept].mean():.3f}, among refused {labels[~kept].mean() if (~kept).any() else 0.0:.3f}"
        )
        reasons = Counter(r["reason"] for r in body["refused"])
        for reason, count in reasons.most_common():
            print(f"  refused {count:>5}: {reason}")

        poses = np.array(h5_poses(data))
        start = time.perf_counter()
        response = client.post(
            "/grasps/evaluate", files={"mesh": ("table.ply", ply)},
            data={"gripper": "franka", "mu": f"{mu:g}", "poses": json.dumps(poses.tolist())},
        )  # fmt: skip
        if response.status_code != 200:
            raise SystemExit(f"POST /grasps/evaluate failed: {response.status_code} {response.text}")
        grasps = response.json()["grasps"]
        took = time.perf_counter() - start
        robust = np.array([g["robust_quality"] for g in grasps], dtype=np.float64)
        quality = np.array([g["quality"] for g in grasps], dtype=np.float64)
        free = np.array([g["collision_free"] for g in grasps], dtype=bool)
        closed = np.array([g.get("contacts") is not None for g in grasps], dtype=bool)
        valid = np.array([g["valid"] for g in grasps], dtype=bool)
        print(f"\n-- quality: POST /grasps/evaluate of {len(grasps)} poses (franka, mu {mu:g}, {took:.1f} s)")
        print(
            f"collision_free {free.mean():.3f} (truth 1.000), closed {closed.mean():.3f}, "
            f"valid {valid.mean():.3f}"
        )
        print(f"AUC vs FleX: robust_quality {auc(robust, labels):.3f}, quality {auc(quality, labels):.3f}")
        print("calibration of robust_quality (FleX success rate per bin):")
        table(calibration(robust, labels, [0.0, 0.2, 0.4, 0.6, 0.8, 0.9, 1.0]),
              ["robust quality", "poses", "mean", "FleX rate"])  # fmt: skip
        service.close()
        client.close()


def h5_poses(data: bytes) -> np.ndarray:
    import h5py

    with h5py.File(io.BytesIO(data), "r") as f:
        return f["grasps/transforms"][()]


def bench_trials(mesh, poses, labels, mass: float, mu: float, n: int, engines: list[str]) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_physics import run_engine, scores, stratified

    from gtp.trial_mujoco import start_collisions

    print(f"\n-- physics trials vs FleX: {n} poses (stratified, seed 0), mass {mass:.4f} kg, friction {mu:g}")
    start = time.perf_counter()
    colliding = start_collisions(mesh, poses, "franka")
    print(
        f"mujoco: {colliding.sum()} of {len(poses)} ({100 * colliding.mean():.2f}%) start in collision with "
        f"the object's hulls ({time.perf_counter() - start:.1f} s)"
    )
    subset = stratified(labels, n)
    truth = labels[subset]
    rows = []
    for engine in engines:
        result, cpu = run_engine(engine, mesh, poses[subset], mu, mass)
        s = scores(result.passed, truth)
        rows.append([
            engine, f"{s['balanced']:.3f}", f"{s['agree']:.3f}", f"{s['tpr']:.3f}", f"{s['tnr']:.3f}",
            f"{result.passed.mean():.3f}", f"{result.closed.mean():.3f}",
            f"{100 * result.start_collision.mean():.2f}", f"{1e3 * cpu / len(subset):.1f}", str(result.hulls),
        ])  # fmt: skip
        passed = result.passed
        print(
            f"{engine}: passes FleX failures {int((passed & ~truth).sum())}, fails FleX successes "
            f"{int((~passed & truth).sum())}; not closed {int((~result.closed).sum())} "
            f"(of them FleX successes {int((~result.closed & truth).sum())})"
        )
        print(load_line(f"after {engine}"))
    print(f"FleX success in the subset {truth.mean():.3f}")
    table(rows, ["engine", "bal.acc", "agree", "TPR", "TNR", "pass", "closed", "start coll %", "cpu ms",
                 "hulls"])  # fmt: skip


def main() -> None:
    p = parser(__doc__)
    p.add_argument("--acronym", type=Path, default=DEFAULT_ACRONYM, help="folder of ACRONYM's example")
    p.add_argument("--n", type=int, default=400, help="poses of the stratified subset for the trials")
    p.add_argument("--engines", default="mujoco,pybullet", help="engines to compare, comma-separated")
    p.add_argument("--skip-trials", action="store_true", help="import and quality only")
    p.add_argument("--skip-service", action="store_true", help="trials only")
    args = p.parse_args()
    header("gtp's judgments against ACRONYM's FleX labels")
    loaded = load(args.acronym)
    if loaded is None:
        print(f"skipped: {args.acronym} is not here (ACRONYM's example is not part of the project)")
        return
    mesh, data, poses, labels, mass, mu = loaded
    print(f"{len(poses)} poses, FleX success {labels.mean():.3f}, mass {mass:.4f} kg, friction {mu:g}")
    if not args.skip_service:
        bench_service(mesh, data, labels, mu)
    if not args.skip_trials:
        bench_trials(mesh, poses, labels, mass, mu, args.n, [e for e in args.engines.split(",") if e])


if __name__ == "__main__":
    main()
