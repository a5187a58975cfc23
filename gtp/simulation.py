"""Physics trial of grasps: a PyBullet shake test. Close the jaws, lift, shake; pass if the object stays held.

The world of one trial (PyBullet DIRECT mode, no GUI, fixed time step and solver iterations):
- the hand starts at the origin with its approach axis pointing down (world -z) and its closing axis along
  world x: a top-down pick followed by a retreat along the approach, whatever the mesh's own frame;
- the object is placed so that the given pose holds: world_from_mesh = world_from_gripper @ gripper_from_mesh;
- the object is a dynamic body whose collision shape is a set of convex hulls (CoACD, or pybullet's V-HACD
  when CoACD is not installed; a convex mesh is its own hull), cached per mesh by sha256; its mass and inertia
  come from the mesh itself at `ShakeTest.density`;
- the hand is one multibody: the palm box is the base, held on a trajectory by a fixed constraint (a mocap
  hand with a force limit), and the two finger boxes slide on prismatic joints along x, closing at
  `close_speed` with at most `close_force` each (a force-limited velocity motor: it stalls on contact and
  keeps squeezing with that force).

A trial: gravity off, close until both fingers stall; gravity on, settle; lift `lift_height`; shake
(`shake_cycles` cycles at `shake_frequency` of +-`shake_amplitude` along world z and +-`shake_angle_deg` about
the closing axis, the axis a two-finger grasp resists worst); hold. Pass: both fingers still touch the object,
the material point that sat at the grasp centre after closing is still between the pads and within
`max_slip` of the centre, and the object turned at most `max_turn_deg` in the hand.

Why not "the centre of mass between the pads": a long object held firmly near its end never has its centre
of mass there. The held point measures whether the grasp itself slipped.

Friction: PyBullet multiplies the two bodies' coefficients, so the fingers get 1 and the object mu; torsional
(spinning) friction is mu * torsion_radius per contact point, a stand-in for the pad's contact patch.

Engines: `simulate_grasps(..., engine=)` runs this PyBullet test ("pybullet", the gripper's boxes) or the
MuJoCo trial of gtp.trial_mujoco ("mujoco": the real hand's model from its robot description, ACRONYM's
protocol). The default (engine None) is "mujoco" for a hand it has a model of when mujoco is installed and
the hand's description files are found, else "pybullet"; the result does not say which ran, the caller
asks `resolve_engine` (bench/bench_physics.py compares the two against ACRONYM's FleX labels).
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from gtp.budget import check_budget
from gtp.gripper import Gripper

# Rated grip force (N per finger) of the presets: Franka Hand continuous force 70 N (its data sheet);
# Robotiq 2F-85 grip force range 20-235 N, the top of the range (Robotiq's manual).
RATED_CLOSE_FORCE = {"franka": 70.0, "robotiq-2f85": 235.0}
# A gripper not in the table closes with this force (the Franka Hand's, the weaker of the two).
DEFAULT_CLOSE_FORCE = 70.0
# Masses (kg) of the hand's bodies: they only need to be plausible, the constraint and motors move them.
_PALM_MASS = 0.7
_FINGER_MASS = 0.05
# Each finger counts as stalled when it moves slower than this share of close_speed ...
_STALL_SHARE = 0.02
# ... for this many steps in a row.
_STALL_STEPS = 5
# The object turns and slips relative to the hand; fingers meeting closer than this closed on nothing.
_EMPTY_WIDTH = 1e-3
# Written into the decomposition cache key, so a change of the decomposition code invalidates old files.
_DECOMPOSITION_VERSION = 2


ENGINES = ("mujoco", "pybullet")


class SimulationUnavailable(RuntimeError):
    """pybullet is not installed: install the `sim` extra (pip install 'gtp[sim]')."""


@dataclass(frozen=True)
class ShakeTest:
    """Every parameter of the shake test; lengths in metres, times in seconds, forces in newtons.

    The defaults were chosen on the demo catalog (planned franka grasps, before any transfer result) so
    that trials are short (about 2.5 simulated seconds) and the shake is harder than a careful pick:
    its peak acceleration (2 pi f)^2 A is 0.8 g along z and its peak angular acceleration 55 rad/s^2.

    time_step            : fixed physics step (PyBullet's default 1/240)
    solver_iterations    : constraint solver iterations per step (50 lets a centred grasp on a 4 cm box
                           creep and turn; 100 holds it)
    close_speed          : finger speed while closing, per finger (the hands' top speeds are 0.1-0.15)
    close_force          : grip force per finger; None takes RATED_CLOSE_FORCE by gripper name, else
                           DEFAULT_CLOSE_FORCE
    close_timeout        : closing stops after this long even if a finger still moves
    settle_time          : gravity on, hand still, before lifting
    lift_height, lift_time : straight lift (smooth cosine profile) along world z
    shake_amplitude      : translation amplitude along world z
    shake_angle_deg      : rotation amplitude about the hand's closing axis
    shake_frequency, shake_cycles : shake rate and length; the amplitude ramps in and out over half a cycle
    hold_time            : hand still after the shake, before the verdict
    density              : object density (kg/m^3), water's: mass = density * volume (the hull's volume when
                           the mesh is not watertight)
    max_slip             : largest move of the held point relative to the hand for a pass
    max_turn_deg         : largest rotation of the object relative to the hand for a pass
    pose_noise_m, pose_noise_deg : std of execution noise on each pose (translation, rotation), drawn from
                           the caller's Generator; 0 simulates the poses as given
    pose_noise_pivot     : depth (m, along the gripper's z) of the point the rotation noise turns about: 0,
                           the flange (the default, as before: 3 degrees there move the grasp centre of a
                           robotiq-2f85, 13 cm deeper, by about 7 mm), or the gripper's centre_depth for
                           rotation about the grasp centre, as gtp.robust.RobustModel draws it
    decomposition        : "coacd" (when importable, else V-HACD) or "vhacd"
    decomposition_threshold : CoACD concavity threshold (smaller: more, tighter hulls)
    hand_force           : force limit of the constraint that moves the hand
    torsion_radius       : radius (m) of the pads' contact patch for torsional friction: the object's
                           spinning friction is mu * torsion_radius (PyBullet's contacts between a box and
                           a hull are a few points, which alone let the object spin freely about the
                           grasp axis)
    """

    time_step: float = 1.0 / 240.0
    solver_iterations: int = 100
    close_speed: float = 0.1
    close_force: float | None = None
    close_timeout: float = 0.6
    settle_time: float = 0.1
    lift_height: float = 0.10
    lift_time: float = 0.5
    shake_amplitude: float = 0.05
    shake_angle_deg: float = 15.0
    shake_frequency: float = 2.0
    shake_cycles: int = 3
    hold_time: float = 0.2
    density: float = 1000.0
    max_slip: float = 0.02
    max_turn_deg: float = 45.0
    pose_noise_m: float = 0.0
    pose_noise_deg: float = 0.0
    pose_noise_pivot: float = 0.0
    decomposition: str = "coacd"
    decomposition_threshold: float = 0.05
    hand_force: float = 2000.0
    torsion_radius: float = 0.005

    def __post_init__(self) -> None:
        positive = ["time_step", "close_speed", "close_timeout", "lift_time", "shake_frequency", "density"]
        positive += ["max_slip", "max_turn_deg", "decomposition_threshold", "hand_force"]
        if self.torsion_radius < 0:
            raise ValueError(f"ShakeTest torsion_radius must be >= 0, got {self.torsion_radius}")
        if not np.isfinite(self.pose_noise_pivot):
            raise ValueError(f"ShakeTest pose_noise_pivot must be finite, got {self.pose_noise_pivot}")
        for key in positive:
            if not getattr(self, key) > 0:
                raise ValueError(f"ShakeTest {key} must be positive, got {getattr(self, key)}")
        if self.solver_iterations < 1 or self.shake_cycles < 0:
            raise ValueError("ShakeTest solver_iterations must be >= 1 and shake_cycles >= 0")
        if self.close_force is not None and not self.close_force > 0:
            raise ValueError(f"ShakeTest close_force must be positive or None, got {self.close_force}")
        if self.decomposition not in ("coacd", "vhacd"):
            raise ValueError(
                f"ShakeTest decomposition must be 'coacd' or 'vhacd', got {self.decomposition!r}"
            )

    def grip_force(self, gripper: Gripper) -> float:
        """The grip force per finger (N) this test closes the gripper with."""
        if self.close_force is not None:
            return self.close_force
        return RATED_CLOSE_FORCE.get(gripper.name, DEFAULT_CLOSE_FORCE)


@dataclass(frozen=True)
class SimulationResult:
    """Shake-test outcomes of k grasps, in the order given.

    passed          : (k,) bool, held through the shake (see the module docstring)
    closed          : (k,) bool, both fingers stalled on the object (False: they met on nothing or one missed)
    width           : (k,) float opening between the finger faces when closing stopped
    contact         : (k, 3, 2) bool, finger -x / +x touching the object after closing, after the lift and
                      at the end
    slip            : (k,) float move of the held point relative to the hand, closing to end (NaN: not closed)
    turn_deg        : (k,) float rotation of the object relative to the hand, closing to end (NaN: not closed)
    com_in_hand     : (k, 3) float object centre of mass in the gripper frame at the end
    start_collision : (k,) bool, the opened hand already overlapped the object's hulls at the start
    seconds         : (k,) float wall time per trial; steps : (k,) int physics steps per trial
    hulls           : number of convex hulls of the object's collision shape
    timing_ms       : decomposition (0 when cached), simulate, total
    """

    passed: np.ndarray
    closed: np.ndarray
    width: np.ndarray
    contact: np.ndarray
    slip: np.ndarray
    turn_deg: np.ndarray
    com_in_hand: np.ndarray
    start_collision: np.ndarray
    seconds: np.ndarray
    steps: np.ndarray
    hulls: int
    timing_ms: dict[str, float] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.passed)


def _pybullet() -> Any:
    """The pybullet module, or SimulationUnavailable saying how to install it."""
    try:
        with _quiet_stdout():  # pybullet prints its build time on import
            import pybullet
    except ImportError as error:
        raise SimulationUnavailable(
            "the shake test needs pybullet; install the sim extra: pip install 'gtp[sim]'"
        ) from error
    return pybullet


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Silence file descriptor 1 (the C libraries print progress there, not through sys.stdout)."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def default_cache_dir() -> Path:
    """The folder convex decompositions are cached in: gtp-convex under the system temp folder."""
    return Path(tempfile.gettempdir()) / "gtp-convex"


def _mesh_key(mesh: trimesh.Trimesh, test: ShakeTest, method: str) -> str:
    """sha256 of the mesh's vertices and faces and of the decomposition settings."""
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(mesh.vertices, dtype="<f8").tobytes())
    digest.update(np.ascontiguousarray(mesh.faces, dtype="<i8").tobytes())
    digest.update(f"{method}:{test.decomposition_threshold}:{_DECOMPOSITION_VERSION}".encode())
    return digest.hexdigest()


def _write_hulls(path: Path, hulls: list[np.ndarray]) -> None:
    """Write (h_i, 3) hull vertex sets as one OBJ, one object each (PyBullet loads it as a compound)."""
    lines, offset = [], 1
    for i, points in enumerate(hulls):
        hull = trimesh.Trimesh(points).convex_hull
        lines.append(f"o hull{i}")
        lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in hull.vertices]
        lines += [f"f {a + offset} {b + offset} {c + offset}" for a, b, c in hull.faces]
        offset += len(hull.vertices)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)  # atomic: a concurrent reader never sees half a file


def _read_hull_count(path: Path) -> int:
    return sum(1 for line in path.read_text().splitlines() if line.startswith("o "))


def _decompose(mesh: trimesh.Trimesh, test: ShakeTest, method: str, work: Path) -> list[np.ndarray]:
    """Convex pieces of the mesh as (h_i, 3) vertex sets, by CoACD or pybullet's V-HACD."""
    if method == "coacd":
        import coacd

        coacd.set_log_level("error")
        parts = coacd.run_coacd(
            coacd.Mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)),
            threshold=test.decomposition_threshold,
            resolution=2000,
            mcts_max_depth=3,
            mcts_iterations=100,
            # Hulls of a few hundred vertices make every contact query slow; 64 keeps the shape.
            decimate=True,
            max_ch_vertex=64,
            seed=0,
        )
        return [np.asarray(v, dtype=np.float64) for v, _ in parts]
    p = _pybullet()
    source, target = work / "in.obj", work / "out.obj"
    mesh.export(source)
    with _quiet_stdout():
        p.vhacd(str(source), str(target), str(work / "vhacd.log"))
    pieces: list[list[list[float]]] = []
    for line in target.read_text().splitlines():
        if line.startswith("o ") or not pieces:
            pieces.append([])
        if line.startswith("v "):
            pieces[-1].append([float(x) for x in line.split()[1:4]])
    return [np.asarray(v) for v in pieces if len(v) >= 4]


def convex_decomposition(
    mesh: trimesh.Trimesh, test: ShakeTest | None = None, cache_dir: Path | None = None
) -> tuple[Path, bool]:
    """Path of an OBJ holding the mesh's convex hulls (one object each), and whether it came from the cache.

    A convex mesh is its own single hull. Otherwise CoACD (test.decomposition "coacd" and importable) or
    pybullet's V-HACD. Cached under cache_dir (default_cache_dir()) by the sha256 of the mesh and settings.
    """
    test = test or ShakeTest()
    method = test.decomposition
    if method == "coacd":
        try:
            import coacd  # noqa: F401
        except ImportError:
            method = "vhacd"
    if mesh.is_convex:
        method = "hull"
    folder = cache_dir or default_cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{_mesh_key(mesh, test, method)}.obj"
    if path.exists():
        return path, True
    if method == "hull":
        hulls = [np.asarray(mesh.vertices, dtype=np.float64)]
    else:
        with tempfile.TemporaryDirectory() as work:
            hulls = _decompose(mesh, test, method, Path(work))
    _write_hulls(path, hulls)
    return path, False


@dataclass(frozen=True)
class _Body:
    """Mass properties of the object: mass (kg), (3,) centre of mass and (4,) xyzw principal frame in the
    mesh frame, (3,) principal moments (kg m^2)."""

    mass: float
    com: np.ndarray
    principal: np.ndarray
    moments: np.ndarray


def _mass_properties(mesh: trimesh.Trimesh, density: float) -> _Body:
    """The object's mass properties at a density; a mesh that is not watertight counts as its hull."""
    solid = mesh if mesh.is_watertight and mesh.volume > 0 else mesh.convex_hull
    solid = solid.copy()
    solid.density = density
    moments, axes = np.linalg.eigh(np.asarray(solid.moment_inertia))  # about the centre of mass
    if np.linalg.det(axes) < 0:
        axes[:, 0] *= -1  # a rotation, not a reflection
    quat = Rotation.from_matrix(axes).as_quat()
    return _Body(float(solid.mass), np.asarray(solid.center_mass), quat, np.maximum(moments, 1e-12))


def mass_properties(mesh: trimesh.Trimesh, density: float = 1000.0) -> tuple[np.ndarray, float]:
    """(3,) centre of mass (mesh frame) and mass (kg) of the object as the shake test weighs it."""
    body = _mass_properties(mesh, density)
    return np.asarray(body.com, dtype=np.float64), body.mass


def _pose_parts(transform: np.ndarray) -> tuple[list[float], list[float]]:
    """Position and xyzw quaternion of a (4, 4) rigid transform."""
    return transform[:3, 3].tolist(), Rotation.from_matrix(transform[:3, :3]).as_quat().tolist()


def _transform(position: Any, quat: Any) -> np.ndarray:
    """(4, 4) rigid transform of a position and an xyzw quaternion."""
    out = np.eye(4)
    out[:3, :3] = Rotation.from_quat(quat).as_matrix()
    out[:3, 3] = position
    return out


# The hand's start in the world: approach (gripper z) down, closing axis (gripper x) along world x.
_WORLD_FROM_HAND0 = np.diag([1.0, -1.0, -1.0, 1.0])


def _hand_target(test: ShakeTest, t: float) -> np.ndarray:
    """(4, 4) world_from_gripper the hand is driven to, t seconds after the lift starts."""
    lift = min(max(t / test.lift_time, 0.0), 1.0)
    z = test.lift_height * (1 - math.cos(math.pi * lift)) / 2
    s = t - test.lift_time
    duration = test.shake_cycles / test.shake_frequency
    angle = 0.0
    if 0.0 < s < duration:
        # Ramp in and out over half a cycle so the hand never has to jump in velocity.
        envelope = min(1.0, 2 * test.shake_frequency * s, 2 * test.shake_frequency * (duration - s))
        wave = envelope * math.sin(2 * math.pi * test.shake_frequency * s)
        z += test.shake_amplitude * wave
        angle = math.radians(test.shake_angle_deg) * wave
    out = _WORLD_FROM_HAND0.copy()
    out[:3, :3] = out[:3, :3] @ Rotation.from_rotvec([angle, 0.0, 0.0]).as_matrix()
    out[2, 3] = z
    return out


class _Scene:
    """One PyBullet client with the object's collision shape and the hand's shapes built once."""

    def __init__(self, mesh: trimesh.Trimesh, hulls: Path, gripper: Gripper, mu: float, test: ShakeTest):
        self.p = p = _pybullet()
        self.test, self.gripper, self.mu = test, gripper, mu
        self.client = p.connect(p.DIRECT)
        p.setPhysicsEngineParameter(
            fixedTimeStep=test.time_step,
            numSolverIterations=test.solver_iterations,
            numSubSteps=0,
            deterministicOverlappingPairs=1,
            physicsClientId=self.client,
        )
        self.body = _mass_properties(mesh, test.density)
        self.object_shape = p.createCollisionShape(
            p.GEOM_MESH, fileName=str(hulls), physicsClientId=self.client
        )
        extents, boxes = gripper.collision_geometry()
        self.box_shapes = [
            p.createCollisionShape(
                p.GEOM_BOX, halfExtents=(e / 2).tolist(), physicsClientId=self.client,
                collisionFramePosition=box[:3, 3].tolist() if i == 2 else [0.0, 0.0, 0.0],
            )
            for i, (e, box) in enumerate(zip(extents, boxes, strict=True))
        ]  # fmt: skip
        self.finger_origins = boxes[:2, :3, 3]  # (2, 3) finger box centres, open

    def close(self) -> None:
        self.p.disconnect(self.client)

    def build(self, world_from_mesh: np.ndarray) -> tuple[int, int, int]:
        """Create the hand at its start and the object at world_from_mesh; (hand, object, constraint) ids."""
        p, c, body = self.p, self.client, self.body
        position, quat = _pose_parts(_WORLD_FROM_HAND0)
        hand = p.createMultiBody(
            _PALM_MASS, self.box_shapes[2], basePosition=position, baseOrientation=quat,
            linkMasses=[_FINGER_MASS] * 2, linkCollisionShapeIndices=self.box_shapes[:2],
            linkVisualShapeIndices=[-1, -1], linkPositions=self.finger_origins.tolist(),
            linkOrientations=[[0, 0, 0, 1]] * 2, linkInertialFramePositions=[[0, 0, 0]] * 2,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2, linkParentIndices=[0, 0],
            linkJointTypes=[p.JOINT_PRISMATIC] * 2, linkJointAxis=[[1, 0, 0], [-1, 0, 0]],
            physicsClientId=c,
        )  # fmt: skip
        travel = self.gripper.max_opening / 2
        for j in (0, 1):
            p.changeDynamics(
                hand, j, lateralFriction=1.0, spinningFriction=1.0, jointLowerLimit=0.0,
                jointUpperLimit=travel, jointDamping=0.0, physicsClientId=c,
            )  # fmt: skip
        p.changeDynamics(hand, -1, lateralFriction=1.0, physicsClientId=c)
        # The jaws of a parallel gripper are coupled (a rack or a linkage): a gear constraint keeps both
        # joints at the same travel, so a grasped object is centred instead of free to drift along x.
        gear = p.createConstraint(
            hand, 0, hand, 1, p.JOINT_GEAR, [1, 0, 0], [0, 0, 0], [0, 0, 0], physicsClientId=c
        )
        p.changeConstraint(
            gear, gearRatio=-1, erp=0.2, maxForce=10 * self.test.grip_force(self.gripper), physicsClientId=c
        )
        constraint = p.createConstraint(
            hand, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], position, childFrameOrientation=quat,
            physicsClientId=c,
        )  # fmt: skip
        p.changeConstraint(constraint, maxForce=self.test.hand_force, physicsClientId=c)
        position, quat = _pose_parts(world_from_mesh)
        obj = p.createMultiBody(
            body.mass, self.object_shape, basePosition=position, baseOrientation=quat,
            baseInertialFramePosition=body.com.tolist(), baseInertialFrameOrientation=body.principal.tolist(),
            physicsClientId=c,
        )  # fmt: skip
        p.changeDynamics(
            obj, -1, localInertiaDiagonal=body.moments.tolist(), lateralFriction=self.mu,
            spinningFriction=self.mu * self.test.torsion_radius, rollingFriction=0.0, linearDamping=0.0,
            angularDamping=0.0, physicsClientId=c,
        )  # fmt: skip
        return hand, obj, constraint

    def touching(self, hand: int, obj: int) -> np.ndarray:
        """(2,) bool: finger -x and finger +x are in contact with the object after the last step."""
        p, c = self.p, self.client
        return np.array(
            [len(p.getContactPoints(hand, obj, linkIndexA=j, physicsClientId=c)) > 0 for j in (0, 1)]
        )

    def frame(self, body: int) -> np.ndarray:
        """(4, 4) world_from_body of a base (the hand's flange, the object's principal frame)."""
        position, quat = self.p.getBasePositionAndOrientation(body, physicsClientId=self.client)
        return _transform(position, quat)

    def close_jaws(self, hand: int) -> tuple[float, int]:
        """Close both fingers with gravity off until both stall; (opening between the faces, steps)."""
        p, c, test = self.p, self.client, self.test
        p.setGravity(0, 0, 0, physicsClientId=c)
        force = test.grip_force(self.gripper)
        for j in (0, 1):
            p.setJointMotorControl2(
                hand, j, p.VELOCITY_CONTROL, targetVelocity=test.close_speed, force=force, physicsClientId=c
            )
        stalled, steps = 0, 0
        for steps in range(1, int(math.ceil(test.close_timeout / test.time_step)) + 1):
            p.stepSimulation(physicsClientId=c)
            states = p.getJointStates(hand, [0, 1], physicsClientId=c)
            slow = all(abs(s[1]) < _STALL_SHARE * test.close_speed for s in states)
            stalled = stalled + 1 if slow else 0
            if stalled >= _STALL_STEPS and steps > _STALL_STEPS:
                break
        travel = sum(s[0] for s in p.getJointStates(hand, [0, 1], physicsClientId=c))
        # Motors at full force can push the fingers a little past the joint limit when nothing stops them.
        return max(self.gripper.max_opening - travel, 0.0), steps

    def carry(self, hand: int, obj: int, constraint: int) -> tuple[np.ndarray, int]:
        """Gravity on: settle, lift, shake, hold. (2, 2) bool finger contacts after the lift and at the end,
        and the steps taken; stops after the lift when the object has left both fingers."""
        p, c, test = self.p, self.client, self.test
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        dt = test.time_step
        settle = int(round(test.settle_time / dt))
        lift = int(round(test.lift_time / dt))
        total = lift + int(round((test.shake_cycles / test.shake_frequency + test.hold_time) / dt))
        contact = np.zeros((2, 2), dtype=bool)
        for _ in range(settle):
            p.stepSimulation(physicsClientId=c)
        for i in range(1, total + 1):
            position, quat = _pose_parts(_hand_target(test, i * dt))
            p.changeConstraint(
                constraint, position, jointChildFrameOrientation=quat, maxForce=test.hand_force,
                physicsClientId=c,
            )  # fmt: skip
            p.stepSimulation(physicsClientId=c)
            if i == lift:
                contact[0] = self.touching(hand, obj)
                if not contact[0].any():
                    return contact, settle + i  # dropped: the rest cannot bring it back
        contact[1] = self.touching(hand, obj)
        return contact, settle + total

    def start_collision(self, hand: int, obj: int) -> bool:
        """Whether the opened hand overlaps the object's hulls by more than half a millimetre at the start."""
        points = self.p.getClosestPoints(hand, obj, 0.0, physicsClientId=self.client)
        return any(point[8] < -5e-4 for point in points)


@dataclass
class TrialRecord:
    """The record of one trial while it runs, in either engine (SimulationResult holds k of them as arrays,
    gather_trials)."""

    passed: bool = False
    closed: bool = False
    width: float = math.nan
    contact: np.ndarray = field(default_factory=lambda: np.zeros((3, 2), dtype=bool))
    slip: float = math.nan
    turn_deg: float = math.nan
    com_in_hand: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    start_collision: bool = False
    steps: int = 0
    seconds: float = 0.0


def _run_trial(scene: _Scene, world_from_mesh: np.ndarray) -> TrialRecord:
    """One shake test of the object placed at world_from_mesh against the hand at its start."""
    start = time.perf_counter()
    hand, obj, constraint = scene.build(world_from_mesh)
    trial = TrialRecord(start_collision=scene.start_collision(hand, obj))
    try:
        trial.width, trial.steps = scene.close_jaws(hand)
        trial.contact[0] = scene.touching(hand, obj)
        trial.closed = bool(trial.contact[0].all()) and trial.width > _EMPTY_WIDTH
        if trial.closed:
            hand_c, obj_c = scene.frame(hand), scene.frame(obj)
            centre = hand_c @ np.array([0.0, 0.0, scene.gripper.centre_depth, 1.0])
            held = np.linalg.solve(obj_c, centre)  # (4,) the held point in the object's frame
            trial.contact[1:], steps = scene.carry(hand, obj, constraint)
            trial.steps += steps
            hand_e, obj_e = scene.frame(hand), scene.frame(obj)
            point = np.linalg.solve(hand_e, obj_e @ held)[:3]  # the held point in the hand frame, at the end
            trial.slip = float(np.linalg.norm(point - [0.0, 0.0, scene.gripper.centre_depth]))
            relative_c = hand_c[:3, :3].T @ obj_c[:3, :3]
            relative_e = hand_e[:3, :3].T @ obj_e[:3, :3]
            trial.turn_deg = float(np.degrees(Rotation.from_matrix(relative_e @ relative_c.T).magnitude()))
            trial.com_in_hand = np.linalg.solve(hand_e, obj_e[:, 3])[:3]
            test = scene.test
            trial.passed = bool(
                trial.contact[2].all()
                and scene.gripper.between_pads(point[None])[0]
                and trial.slip <= test.max_slip
                and trial.turn_deg <= test.max_turn_deg
            )
    finally:
        scene.p.removeConstraint(constraint, physicsClientId=scene.client)
        scene.p.removeBody(obj, physicsClientId=scene.client)
        scene.p.removeBody(hand, physicsClientId=scene.client)
    trial.seconds = time.perf_counter() - start
    return trial


def _noisy(
    poses: np.ndarray, test: ShakeTest, rng: np.random.Generator | Sequence[np.random.Generator]
) -> np.ndarray:
    """noisy_poses with the test's execution noise."""
    return noisy_poses(poses, test.pose_noise_m, test.pose_noise_deg, test.pose_noise_pivot, rng)


def noisy_poses(
    poses: np.ndarray,
    metres: float,
    degrees: float,
    pivot_depth: float,
    rng: np.random.Generator | Sequence[np.random.Generator],
) -> np.ndarray:
    """(k, 4, 4) poses moved by execution noise in the gripper frame, the draw both engines' trials make:
    a rotation of std `degrees` per axis about the point `pivot_depth` along the gripper's z, and a shift of
    std `metres` per axis (none when both are 0).

    rng: one Generator for all k poses (drawn in order), or k Generators, pose i's noise from rng[i] (so a
    trial's noise depends only on its own Generator, not on the trials simulated with it). The draws are
    made either way, so the Generators advance the same for any noise level.
    """
    if isinstance(rng, np.random.Generator):
        draws = rng.standard_normal((len(poses), 6))
    else:
        if len(rng) != len(poses):
            raise ValueError(f"{len(poses)} poses but {len(rng)} Generators; give one per pose or one")
        draws = np.array([g.standard_normal(6) for g in rng]).reshape(len(poses), 6)
    noise = np.tile(np.eye(4), (len(poses), 1, 1))
    noise[:, :3, :3] = Rotation.from_rotvec(draws[:, :3] * math.radians(degrees)).as_matrix()
    pivot = np.array([0.0, 0.0, pivot_depth])
    noise[:, :3, 3] = draws[:, 3:] * metres + pivot - noise[:, :3, :3] @ pivot
    return poses @ noise


def repeat_trials(
    poses: np.ndarray,
    keys: Sequence[int],
    trials: int,
    seed: Sequence[int],
    first: Sequence[int] | None = None,
) -> tuple[np.ndarray, list[np.random.Generator]]:
    """K = trials trials of each of k poses: (k * K, 4, 4) poses, each repeated K times in a row, and the
    k * K Generators to pass to simulate_grasps as rng.

    Trial j of pose i draws its execution noise from default_rng([*seed, keys[i], first[i] + j]) (first
    defaults to 0): a trial's noise depends on its grasp's key and its trial number only, not on the other
    poses, the batch, or K, so the first trials of a run with K = 5 are those of a run with K = 1, and a
    second run started at first = the trials already recorded draws fresh noise.
    """
    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    poses = np.asanyarray(poses, dtype=np.float64)
    starts = [0] * len(poses) if first is None else [int(f) for f in first]
    if len(keys) != len(poses) or len(starts) != len(poses):
        raise ValueError(f"{len(poses)} poses but {len(keys)} keys and {len(starts)} first trial numbers")
    rngs = [
        np.random.default_rng([*seed, int(key), start + j])
        for key, start in zip(keys, starts, strict=True)
        for j in range(trials)
    ]
    return np.repeat(poses, trials, axis=0), rngs


def mujoco_available(gripper: Gripper) -> bool:
    """Whether the MuJoCo trial can run this gripper here: mujoco importable, a model of the hand, its
    description files present."""
    try:
        import mujoco  # noqa: F401

        from gtp.hand_mjcf import HandUnavailable, hand_model

        hand_model(gripper.name)
    except (ImportError, ValueError, HandUnavailable):
        return False
    return True


def resolve_engine(engine: str | None, gripper: Gripper) -> str:
    """The engine a trial of this gripper runs in: the one asked for, or by default "mujoco" where it can
    run the gripper (mujoco_available) and "pybullet" elsewhere. ValueError for an unknown engine, or
    "mujoco" for a gripper it has no model of."""
    if engine is None:
        return "mujoco" if mujoco_available(gripper) else "pybullet"
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if engine == "mujoco":
        from gtp.hand_mjcf import HANDS

        if gripper.name not in HANDS:
            raise ValueError(
                f"the MuJoCo trial has a model of {', '.join(sorted(HANDS))} only, not {gripper.name!r}; "
                "use engine pybullet for this gripper"
            )
    return engine


def simulate_grasps(
    mesh: trimesh.Trimesh,
    poses: np.ndarray,
    gripper: Gripper,
    mu: float,
    *,
    rng: np.random.Generator | Sequence[np.random.Generator],
    test: ShakeTest | None = None,
    cache_dir: Path | None = None,
    engine: str | None = "pybullet",
    mass: float | None = None,
    workers: int | None = 1,
) -> SimulationResult:
    """SimulationResult of the physics trial of (k, 4, 4) mesh_from_gripper poses on the mesh, in order.

    mu: the object's friction coefficient against the finger pads. rng: execution noise (test.pose_noise_*),
    one Generator for all poses or one per pose (repeat a pose K times with K Generators for K trials).
    engine: "pybullet" (this module's shake test), "mujoco" (gtp.trial_mujoco, with test's grip force,
    density and noise) or None for resolve_engine's default. mass: the object's mass in kg (None: density
    times volume). workers: processes for the MuJoCo trials (None: every core); the PyBullet test runs in
    this process.
    Each trial builds the hand and the object afresh in one PyBullet client, so a trial's result does not
    depend on the trials before it. Raises SimulationUnavailable when the engine is not installed.
    """
    test = test or ShakeTest()
    if mass is not None and not mass > 0:
        raise ValueError(f"mass must be positive (kg), got {mass}")
    if resolve_engine(engine, gripper) == "mujoco":
        from gtp.trial_mujoco import simulate_grasps as mujoco_trials
        from gtp.trial_mujoco import trial_of

        return mujoco_trials(
            mesh, poses, gripper.name, mu, rng=rng, mass=mass, trial=trial_of(test), workers=workers,
            cache_dir=cache_dir,
        )  # fmt: skip
    if mass is not None:
        test = replace(test, density=mass / _mass_properties(mesh, 1.0).mass)
    poses = np.asanyarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses must be (k, 4, 4) gripper poses, got shape {poses.shape}")
    if not mu >= 0:
        raise ValueError(f"mu must be a friction coefficient >= 0, got {mu}")
    noisy = _noisy(poses, test, rng)
    start = time.perf_counter()
    hulls, cached = convex_decomposition(mesh, test, cache_dir)
    decomposed = time.perf_counter()
    scene = _Scene(mesh, hulls, gripper, mu, test)
    trials = []
    try:
        for pose in noisy:
            check_budget()
            world_from_mesh = _WORLD_FROM_HAND0 @ np.linalg.inv(pose)
            trials.append(_run_trial(scene, world_from_mesh))
    finally:
        scene.close()
    done = time.perf_counter()
    timing = {
        "decomposition": 0.0 if cached else (decomposed - start) * 1e3,
        "simulate": (done - decomposed) * 1e3,
        "total": (done - start) * 1e3,
    }
    return gather_trials(trials, _read_hull_count(hulls), timing)


def gather_trials(trials: Sequence[TrialRecord], hulls: int, timing: dict[str, float]) -> SimulationResult:
    """The SimulationResult of k trial records (either engine's)."""
    k = len(trials)
    return SimulationResult(
        passed=np.array([t.passed for t in trials], dtype=bool),
        closed=np.array([t.closed for t in trials], dtype=bool),
        width=np.array([t.width for t in trials], dtype=np.float64),
        contact=np.array([t.contact for t in trials], dtype=bool).reshape(k, 3, 2),
        slip=np.array([t.slip for t in trials], dtype=np.float64),
        turn_deg=np.array([t.turn_deg for t in trials], dtype=np.float64),
        com_in_hand=np.array([t.com_in_hand for t in trials], dtype=np.float64).reshape(k, 3),
        start_collision=np.array([t.start_collision for t in trials], dtype=bool),
        seconds=np.array([t.seconds for t in trials], dtype=np.float64),
        steps=np.array([t.steps for t in trials], dtype=np.int64),
        hulls=hulls,
        timing_ms=timing,
    )
