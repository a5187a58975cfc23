"""The physics trials side by side: PyBullet's shake test and the MuJoCo trial against ACRONYM's FleX labels.

1. ACRONYM's example object (a small table, 2,000 Franka Hand poses, each labelled by ACRONYM's FleX trial,
   every one collision-free for the open hand), from ../shared/acronym (CC BY-NC 4.0: read there, never
   copied into the project; skipped when absent). A stratified subset of --n poses (FleX successes and
   failures in their proportion, seed 0), the same for both engines, with the object's mass and friction
   from the file: balanced accuracy and agreement against FleX, pass rates, poses starting in collision,
   CPU ms per trial (one process: CPU time over the trials) and wall ms per trial. The MuJoCo trial also
   checks all 2,000 poses for starting in collision. Every figure on the table is in-sample: the MuJoCo
   trial's few constants were set looking at it.
2. A sanity object with an analytical answer (not ACRONYM's): a 4 x 4 x 6 cm box held at its centre with
   the approach along its long side, so gravity pulls it out along the pads. The hand holds it when the
   pads' friction 2 mu F (F the MuJoCo trial's grip per finger, 10 N) exceeds its weight with the shake's
   peak acceleration m (g + a); it drops it otherwise. Mass and friction are varied across that line.

    .venv/bin/python bench/bench_physics.py [--n 400] [--engines mujoco,pybullet] [--acronym DIR]
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import _common  # noqa: F401  (first: it imports gtp before numpy)
import numpy as np
import trimesh
from _common import REPO, header, load_line, parser, table

from gtp.gripper import FRANKA
from gtp.simulation import simulate_grasps
from gtp.trial_mujoco import MujocoTrial, start_collisions

DEFAULT_ACRONYM = REPO.parent / "shared" / "acronym"


def load_acronym(folder: Path) -> tuple[trimesh.Trimesh, np.ndarray, np.ndarray, float, float] | None:
    """The table's mesh (metres), (2000, 4, 4) poses, (2000,) FleX labels, mass (kg) and friction."""
    import h5py

    files = sorted(folder.glob("*.h5")) if folder.is_dir() else []
    if not files:
        return None
    with h5py.File(files[0], "r") as f:
        poses = f["grasps/transforms"][()]
        labels = f["grasps/qualities/flex/object_in_gripper"][()].astype(bool)
        scale = float(f["object/scale"][()])
        mass, friction = float(f["object/mass"][()]), float(f["object/friction"][()])
        name = Path(f["object/file"][()].decode()).name
    mesh = trimesh.load(folder / name, force="mesh")
    mesh.apply_scale(scale)
    return mesh, poses, labels, mass, friction


def stratified(labels: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """Indices of n poses, successes and failures in their proportion, drawn at random (sorted)."""
    rng = np.random.default_rng(seed)
    good, bad = np.flatnonzero(labels), np.flatnonzero(~labels)
    k = int(round(n * len(good) / len(labels)))
    return np.sort(
        np.concatenate([rng.choice(good, k, replace=False), rng.choice(bad, n - k, replace=False)])
    )


def scores(passed: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    tpr = float((passed & truth).sum() / max(truth.sum(), 1))
    tnr = float((~passed & ~truth).sum() / max((~truth).sum(), 1))
    return {"balanced": (tpr + tnr) / 2, "agree": float((passed == truth).mean()), "tpr": tpr, "tnr": tnr}


def run_engine(engine: str, mesh, poses, mu: float, mass: float) -> tuple[object, float]:
    """(SimulationResult, CPU seconds) of the engine's trials of the poses in this process."""
    # The decomposition is cached per mesh; compute it outside the timing.
    simulate_grasps(mesh, poses[:1], FRANKA, mu, rng=np.random.default_rng(0), engine=engine, mass=mass)
    cpu = time.process_time()
    result = simulate_grasps(mesh, poses, FRANKA, mu, rng=np.random.default_rng(0), engine=engine, mass=mass)
    return result, time.process_time() - cpu


def bench_acronym(folder: Path, n: int, engines: list[str]) -> None:
    print(f"\n-- ACRONYM table vs FleX ({folder})")
    data = load_acronym(folder)
    if data is None:
        print(f"skipped: {folder} is not here (ACRONYM's example is not part of the project)")
        return
    mesh, poses, labels, mass, mu = data
    print(f"{len(poses)} poses, FleX success {labels.mean():.3f}, mass {mass:.4f} kg, friction {mu:g}")
    start = time.perf_counter()
    colliding = start_collisions(mesh, poses, "franka")
    print(
        f"mujoco: {colliding.sum()} of {len(poses)} poses ({100 * colliding.mean():.2f}%) start in collision "
        f"with the object's hulls ({time.perf_counter() - start:.1f} s with the decomposition)"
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
            f"{100 * result.start_collision.mean():.2f}", f"{1e3 * cpu / len(subset):.1f}",
            f"{1e3 * result.seconds.mean():.1f}", str(result.hulls),
        ])  # fmt: skip
        print(load_line(f"after {engine}"))
    print(f"{len(subset)} poses (stratified), FleX success {truth.mean():.3f}; all figures in-sample")
    table(rows, ["engine", "bal.acc", "agree", "TPR", "TNR", "pass", "closed", "start coll %", "cpu ms",
                 "wall ms", "hulls"])  # fmt: skip


def bench_box(engines: list[str]) -> None:
    print("\n-- sanity object: 4 x 4 x 6 cm box held at its centre, gravity along the pads")
    box = trimesh.creation.box(extents=(0.04, 0.04, 0.06))
    pose = np.eye(4)
    pose[2, 3] = -FRANKA.centre_depth  # the grasp centre at the box's centre, approach along its long side
    trial = MujocoTrial()
    force = trial.grip_force("franka")
    accel = (2 * math.pi * trial.shake_frequency) ** 2 * trial.shake_amplitude
    rows = []
    for mass, mu in [(0.2, 1.0), (0.2, 0.5), (0.4, 0.5), (1.0, 0.5), (2.0, 0.5), (0.2, 0.1), (0.2, 0.05)]:
        holds = 2 * mu * force > mass * (9.81 + accel)
        row = [f"{mass:g} kg, mu {mu:g}", f"{2 * mu * force:.0f} N vs {mass * (9.81 + accel):.0f} N",
               "holds" if holds else "drops"]  # fmt: skip
        for engine in engines:
            result = simulate_grasps(
                box, pose[None], FRANKA, mu, rng=np.random.default_rng(0), engine=engine, mass=mass
            )
            row.append("holds" if result.passed[0] else "drops")
        rows.append(row)
    table(rows, ["box", "friction vs load (mujoco)", "expected (mujoco)", *engines])


def main() -> None:
    p = parser(__doc__)
    p.add_argument("--acronym", type=Path, default=DEFAULT_ACRONYM, help="folder of ACRONYM's example")
    p.add_argument("--n", type=int, default=400, help="poses of the stratified subset")
    p.add_argument("--engines", default="mujoco,pybullet", help="engines to compare, comma-separated")
    args = p.parse_args()
    engines = [e for e in args.engines.split(",") if e]
    header("physics trials side by side")
    bench_box(engines)
    bench_acronym(args.acronym, args.n, engines)


if __name__ == "__main__":
    main()
