"""Physics trial of grasps in MuJoCo, after ACRONYM's protocol: close at the pose, then lift and shake with
gravity along the approach; success when the object is still in the hand.

The world of one trial (MuJoCo, no rendering, fixed time step, implicit integration):
- the hand is the real hand's model generated from its robot description (gtp.hand_mjcf: the hand's
  collision mesh, the fingers' collision boxes, the prismatic finger joints with the mimic as an
  equality constraint), its root body in the gtp gripper frame (z approach, x closing, origin at the
  mounting face). It starts at the origin with the approach pointing down (world -z), the closing axis
  along world x, and is driven kinematically along the trajectory: each step sets its pose and velocity,
  so contacts see the hand's true motion. Its root body is far heavier than any object (_HAND_MASS), so
  the contacts barely push it within a step;
- each finger is pushed closed by a constant force per finger (ACRONYM_GRIP_FORCE, 10 N, by default: the
  grip of ACRONYM's FleX trials, which resists far less torque than the Franka Hand's rated 70 N; the rated
  force is `close_force=None`), against joint damping that sets the free closing speed `close_speed`: it
  stops on contact and keeps squeezing with that force;
- the object is a free body placed so that the given pose holds (world_from_mesh = world_from_gripper @
  gripper_from_mesh); its collision shape is a set of convex hulls (CoACD at a tight concavity threshold,
  cached per mesh by sha256; a convex mesh is its own hull), its mass the given mass (else density times
  volume) with the mesh's own centre of mass and inertia, and its friction the given coefficient (used for
  every contact with the hand). While the fingers close it floats free without gravity, as in ACRONYM's
  trial (closing_damping_time can damp its motion instead, as if it rested where it is; measured against
  FleX, the free object agrees better: bench/results/judgments.md).

The protocol ("acronym"; ACRONYM's physics trial as its data describes it: the gripper closes on the object
without gravity, then gravity acts along the approach while the hand shakes; the shake's form follows the
FleX grasping scenes of the same group, translation along the approach and rotation about the closing
axis, at a rate that keeps a trial short): gravity off, close until both fingers stall; gravity on along
the approach (world -z), settle; lift `lift_height` against gravity; shake (`shake_cycles` at
`shake_frequency`, +-`shake_amplitude` along the approach and +-`shake_angle_deg` about the closing axis,
amplitude ramped in and out); hold. The amplitudes (6 cm, 30 degrees) and the 10 N grip were chosen by
measurement against ACRONYM's FleX labels of its example table (bench/bench_judgments.py,
bench/results/judgments.md: the rotation about the closing axis is what separates FleX's failures, which
follow the distance of the centre of mass from that axis); they are in-sample there.
Success: the fingers closed on the object (both touch it, the pads did not meet) and both fingers still
touch it at the end, which is what ACRONYM's label `object_in_gripper` records. A finger touches
the object when it is within _TOUCH of it.
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from gtp.budget import check_budget
from gtp.hand_mjcf import HandModel, hand_model
from gtp.simulation import (
    RATED_CLOSE_FORCE,
    ShakeTest,
    SimulationResult,
    SimulationUnavailable,
    TrialRecord,
    gather_trials,
    noisy_poses,
)

ENGINE = "mujoco"
PROTOCOL = "acronym"
# Most vertices of one convex hull of the object (CoACD simplifies larger ones).
_HULL_VERTICES = 64
# Written into the hull cache key, so a change of the decomposition invalidates old files.
_HULLS_VERSION = 1
# A finger counts as stalled when it moves slower than this share of close_speed for _STALL_STEPS steps.
_STALL_SHARE = 0.02
_STALL_STEPS = 25
# Pads closer than this closed on nothing.
_EMPTY_WIDTH = 1e-3
# A finger within this distance of the object touches it (a held object's contacts flicker by fractions of
# a millimetre from step to step).
_TOUCH = 5e-4
# Fewest trials worth a process of their own (simulate_grasps).
_MIN_PER_PROCESS = 16
# Mass (kg) of the driven hand's root body (see _World).
_HAND_MASS = 1000.0
# Grip force (N per finger) of the default trial (MujocoTrial.close_force): the grasp force limit of the
# FleX grasping scenes of ACRONYM's group, 10 N.
ACRONYM_GRIP_FORCE = 10.0
# Overlap (m) of the open hand with the object's hulls that counts as starting in collision.
_START_OVERLAP = 5e-4


@dataclass(frozen=True)
class MujocoTrial:
    """Every parameter of the MuJoCo trial; lengths in metres, times in seconds, forces in newtons.

    time_step            : fixed physics step
    close_speed          : finger speed while closing, per finger
    close_force          : grip force per finger (ACRONYM_GRIP_FORCE); None takes the hand's rated force
                           (RATED_CLOSE_FORCE)
    close_timeout        : closing stops after this long even if a finger still moves
    settle_time          : gravity on, hand still, before lifting
    lift_height, lift_time : lift against gravity (smooth cosine profile)
    shake_amplitude      : translation amplitude along the approach
    shake_angle_deg      : rotation amplitude about the closing axis
    shake_frequency, shake_cycles : shake rate and length; the amplitude ramps in and out over half a cycle
    hold_time            : hand still after the shake, before the verdict
    density              : object density (kg/m^3) when no mass is given
    patch_radius         : radius of a contact patch for torsional friction (mu * patch_radius per contact
                           point); 0 by default: a flat pad on a flat face already touches at several
                           points across the overlap, whose friction resists turning
    contact_timeconst    : MuJoCo contact stiffness (solref time constant; at least twice time_step)
    decomposition_threshold : CoACD concavity threshold (smaller: more, tighter hulls)
    closing_damping_time : while the fingers close, the object's motion is damped with this time constant
                           (damping = mass / time, inertia / time), as if it rested where it is: it moves
                           as far as the fingers push it instead of being kicked off by the first finger
                           to touch and floating away; None (the default, ACRONYM's) closes on a
                           free-floating object
    pose_noise_m, pose_noise_deg, pose_noise_pivot : execution noise as in gtp.simulation.ShakeTest
    multiccd             : MuJoCo's multi-point contacts between convex shapes (a flat pad on a flat face
                           touches at several points, whose friction resists turning); off, each pair of
                           shapes touches at one point and only patch_radius resists turning
    """

    time_step: float = 0.002
    close_speed: float = 0.1
    close_force: float | None = ACRONYM_GRIP_FORCE
    close_timeout: float = 0.6
    settle_time: float = 0.2
    lift_height: float = 0.1
    lift_time: float = 0.3
    shake_amplitude: float = 0.06
    shake_angle_deg: float = 30.0
    shake_frequency: float = 2.0
    shake_cycles: int = 2
    hold_time: float = 0.1
    density: float = 1000.0
    patch_radius: float = 0.0
    contact_timeconst: float = 0.004
    decomposition_threshold: float = 0.02
    closing_damping_time: float | None = None
    pose_noise_m: float = 0.0
    pose_noise_deg: float = 0.0
    pose_noise_pivot: float = 0.0
    multiccd: bool = True

    def __post_init__(self) -> None:
        positive = ["time_step", "close_speed", "close_timeout", "lift_time", "shake_frequency", "density"]
        positive += ["decomposition_threshold", "contact_timeconst"]
        for key in positive:
            if not getattr(self, key) > 0:
                raise ValueError(f"MujocoTrial {key} must be positive, got {getattr(self, key)}")
        if self.shake_cycles < 0 or self.patch_radius < 0:
            raise ValueError("MujocoTrial shake_cycles and patch_radius must be >= 0")
        if self.close_force is not None and not self.close_force > 0:
            raise ValueError(f"MujocoTrial close_force must be positive or None, got {self.close_force}")
        if self.pose_noise_m < 0 or self.pose_noise_deg < 0:
            raise ValueError("MujocoTrial pose noise must be >= 0")

    def grip_force(self, hand: str) -> float:
        """The grip force per finger (N) this trial closes the hand with."""
        return self.close_force if self.close_force is not None else RATED_CLOSE_FORCE.get(hand, 70.0)


def _mujoco() -> Any:
    try:
        import mujoco
    except ImportError as error:
        raise SimulationUnavailable(
            "the MuJoCo trial needs mujoco; install the sim extra: pip install 'gtp[sim]'"
        ) from error
    return mujoco


def _cache_dir() -> Path:
    return Path(tempfile.gettempdir()) / "gtp-convex"


def collision_hulls(
    mesh: trimesh.Trimesh, threshold: float, cache_dir: Path | None = None
) -> list[np.ndarray]:
    """Vertex sets of the convex hulls the object collides as: the mesh itself when convex, else CoACD's
    decomposition at the concavity threshold (cached by the sha256 of the mesh and settings)."""
    if mesh.is_convex:
        return [np.asarray(mesh.vertices, dtype=np.float64)]
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(mesh.vertices, dtype="<f8").tobytes())
    digest.update(np.ascontiguousarray(mesh.faces, dtype="<i8").tobytes())
    digest.update(f"mujoco-coacd:{threshold}:{_HULL_VERTICES}:{_HULLS_VERSION}".encode())
    folder = cache_dir or _cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{digest.hexdigest()}.npz"
    if path.exists():
        with np.load(path) as stored:
            return [stored[f"arr_{i}"] for i in range(len(stored.files))]
    try:
        import coacd
    except ImportError as error:
        raise SimulationUnavailable(
            "the MuJoCo trial decomposes concave meshes with coacd (the sim extra)"
        ) from error
    coacd.set_log_level("error")
    parts = coacd.run_coacd(
        coacd.Mesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)),
        threshold=threshold,
        resolution=2000,
        mcts_max_depth=3,
        mcts_iterations=150,
        preprocess_mode="auto",
        decimate=True,
        max_ch_vertex=_HULL_VERTICES,
        seed=0,
    )
    hulls = [np.asarray(v, dtype=np.float64) for v, _ in parts if len(v) >= 4]
    tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
    np.savez(tmp, *hulls)
    os.replace(tmp, path)
    return hulls


def _fmt(values: Any) -> str:
    return " ".join(f"{v:.9g}" for v in np.asarray(values, dtype=np.float64).ravel())


def _inertial(
    mesh: trimesh.Trimesh, mass: float | None, density: float
) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, (3,) centre of mass and (3, 3) inertia about it, in the mesh frame: the mesh's own
    distribution scaled to the given mass (a mesh that is not watertight counts as its hull)."""
    solid = mesh if mesh.is_watertight and mesh.volume > 0 else mesh.convex_hull
    solid = solid.copy()
    solid.density = density
    scale = 1.0 if mass is None else mass / float(solid.mass)
    inertia = np.asarray(solid.moment_inertia, dtype=np.float64) * scale
    return float(solid.mass) * scale, np.asarray(solid.center_mass, dtype=np.float64), inertia


def world_xml(hand: HandModel, hulls: list[np.ndarray], mass: float, com: np.ndarray, inertia: np.ndarray,
              mu: float, force: float, trial: MujocoTrial) -> str:  # fmt: skip
    """The MJCF of one trial's world: the hand (free, driven), the object (free) and the finger actuators."""
    # The object's body frame sits at its centre of mass (the mesh frame moved by com): a frame far from
    # the mass makes the free joint's inertia badly conditioned.
    meshes = "".join(f'<mesh name="object_{i}" vertex="{_fmt(h - com)}"/>' for i, h in enumerate(hulls))
    geoms = "".join(f'<geom class="object" type="mesh" mesh="object_{i}"/>' for i in range(len(hulls)))
    full = _fmt([inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]])
    solref = f"{trial.contact_timeconst:.6g} 1"
    # Each finger: a constant closing force against the joint's damping, which sets the free closing speed
    # (damping is integrated implicitly, so a stiff drive stays stable); stalled, the finger squeezes with
    # the full force.
    actuators = "".join(
        f'<motor joint="{j}" gear="1" ctrlrange="{-force:.6g} {force:.6g}"/>' for j in hand.finger_joints
    )
    root = f'<body name="{hand.hand_body}">'
    hand_body = hand.body.replace(
        root, f'<body name="{hand.hand_body}" gravcomp="1"><freejoint name="hand_free"/>', 1
    )
    return f"""<mujoco model="gtp_trial">
<compiler angle="radian" autolimits="true" boundmass="1e-6" boundinertia="1e-10"/>
<option timestep="{trial.time_step:.6g}" integrator="implicitfast" cone="elliptic" impratio="10"
        gravity="0 0 0"><flag multiccd="{"enable" if trial.multiccd else "disable"}"/></option>
<default>
  <geom contype="1" conaffinity="1" condim="4" solref="{solref}" solimp="0.95 0.99 0.001"/>
  <default class="pad"><geom friction="1 0.005 0.0001" density="0"/></default>
  <default class="palm"><geom friction="1 0.005 0.0001" density="0"/></default>
  <default class="object"><geom priority="1" density="0"
      friction="{mu:.6g} {mu * trial.patch_radius:.6g} 0.0001"/></default>
</default>
<asset>{hand.assets}{meshes}</asset>
<worldbody>
  {hand_body}
  <body name="object"><freejoint name="object_free"/>
    <inertial pos="0 0 0" mass="{mass:.9g}" fullinertia="{full}"/>{geoms}</body>
</worldbody>
<contact>{hand.exclude}</contact>
<equality>{hand.equality}</equality>
<actuator>{actuators}</actuator>
</mujoco>"""


# The hand's start in the world: approach (gripper z) down, closing axis (gripper x) along world x.
_WORLD_FROM_HAND0 = np.diag([1.0, -1.0, -1.0, 1.0])


def _hand_target(trial: MujocoTrial, t: float) -> np.ndarray:
    """(4, 4) world_from_gripper the hand is driven to, t seconds after the lift starts."""
    lift = min(max(t / trial.lift_time, 0.0), 1.0)
    z = trial.lift_height * (1 - math.cos(math.pi * lift)) / 2
    s = t - trial.lift_time
    duration = trial.shake_cycles / trial.shake_frequency
    angle = 0.0
    if 0.0 < s < duration:
        envelope = min(1.0, 2 * trial.shake_frequency * s, 2 * trial.shake_frequency * (duration - s))
        wave = envelope * math.sin(2 * math.pi * trial.shake_frequency * s)
        z += trial.shake_amplitude * wave
        angle = math.radians(trial.shake_angle_deg) * wave
    out = _WORLD_FROM_HAND0.copy()
    out[:3, :3] = out[:3, :3] @ Rotation.from_rotvec([angle, 0.0, 0.0]).as_matrix()
    out[2, 3] = z
    return out


def _wxyz(matrix: np.ndarray) -> np.ndarray:
    x, y, z, w = Rotation.from_matrix(matrix).as_quat()
    return np.array([w, x, y, z])


def _wxyz_many(matrices: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(matrices).as_quat()[:, [3, 0, 1, 2]]


def _matrix(position: np.ndarray, wxyz: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_quat([wxyz[1], wxyz[2], wxyz[3], wxyz[0]]).as_matrix()
    out[:3, 3] = position
    return out


class _World:
    """One compiled MuJoCo model of the hand and the object, reused for every trial of the batch."""

    def __init__(self, hand: HandModel, hulls: list[np.ndarray], mesh: trimesh.Trimesh, mu: float,
                 mass: float | None, trial: MujocoTrial):  # fmt: skip
        mj = self.mj = _mujoco()
        self.hand, self.trial = hand, trial
        self.force = trial.grip_force(hand.name)
        mass_kg, self.com, inertia = _inertial(mesh, mass, trial.density)
        self.mass, self.inertia = mass_kg, inertia
        xml = world_xml(hand, hulls, mass_kg, self.com, inertia, mu, self.force, trial)
        self.model = mj.MjModel.from_xml_string(xml)
        self.data = mj.MjData(self.model)
        m = self.model
        body = lambda name: mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, name)  # noqa: E731
        joint = lambda name: mj.mj_name2id(m, mj.mjtObj.mjOBJ_JOINT, name)  # noqa: E731
        self.object_body = body("object")
        self.hand_root = body(hand.hand_body)
        self.finger_bodies = [body(b) for b in hand.finger_bodies]
        self.finger_geoms = [np.flatnonzero(m.geom_bodyid == b) for b in self.finger_bodies]
        self.object_geoms = np.flatnonzero(m.geom_bodyid == self.object_body)
        hand_bodies = [i for i in range(m.nbody) if m.body_rootid[i] == self.hand_root]
        self.is_hand = np.zeros(m.nbody, dtype=bool)
        self.is_hand[hand_bodies] = True
        free = joint("hand_free")
        self.hand_q, self.hand_v = m.jnt_qposadr[free], m.jnt_dofadr[free]
        obj = joint("object_free")
        self.object_q, self.object_v = m.jnt_qposadr[obj], m.jnt_dofadr[obj]
        fingers = [joint(j) for j in hand.finger_joints]
        self.finger_q = [m.jnt_qposadr[j] for j in fingers]
        self.finger_v = [m.jnt_dofadr[j] for j in fingers]
        # The hand is driven by setting its pose and velocity every step; the contacts still push it within
        # a step, and setting it back would let a held object slip by that much each step. A hand far
        # heavier than any object is barely pushed (the fingers keep their own, real masses).
        scale = _HAND_MASS / float(m.body_mass[self.hand_root])
        m.body_mass[self.hand_root] *= scale
        m.body_inertia[self.hand_root] *= scale
        # Closing force against damping: the free closing speed is close_speed (see world_xml).
        m.dof_damping[self.finger_v] = self.force / trial.close_speed
        moment = float(np.trace(self.inertia)) / 3
        tau = trial.closing_damping_time
        self.closing_damping = np.zeros(6) if tau is None else np.array([self.mass] * 3 + [moment] * 3) / tau
        # The hand's trajectory after closing is the same for every trial: its pose (7,) and velocity (6,)
        # at each step, computed once.
        dt = trial.time_step
        lift = int(round(trial.lift_time / dt))
        self.lift_steps = lift
        total = lift + int(round((trial.shake_cycles / trial.shake_frequency + trial.hold_time) / dt))
        poses = np.array([_hand_target(trial, i * dt) for i in range(total + 1)])
        self.path_q = np.concatenate([poses[:-1, :3, 3], _wxyz_many(poses[:-1, :3, :3])], axis=1)
        linear = (poses[1:, :3, 3] - poses[:-1, :3, 3]) / dt
        turns = Rotation.from_matrix(np.transpose(poses[:-1, :3, :3], (0, 2, 1)) @ poses[1:, :3, :3])
        self.path_v = np.concatenate([linear, turns.as_rotvec() / dt], axis=1)  # body-frame angular
        self.rest_q = np.concatenate([_WORLD_FROM_HAND0[:3, 3], _wxyz(_WORLD_FROM_HAND0[:3, :3])])

    def contacts(self) -> tuple[np.ndarray, float]:
        """(2,) bool fingers touching the object, and the deepest overlap of the hand with the object."""
        m, d = self.model, self.data
        touching = np.zeros(2, dtype=bool)
        deepest = 0.0
        for i in range(d.ncon):
            c = d.contact[i]
            b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
            if self.object_body not in (b1, b2):
                continue
            other = b2 if b1 == self.object_body else b1
            if not self.is_hand[other]:
                continue
            deepest = min(deepest, c.dist)
            for k, finger in enumerate(self.finger_bodies):
                touching[k] |= other == finger
        for k in [int(i) for i in np.flatnonzero(~touching)]:
            touching[k] = any(
                self.mj.mj_geomDistance(m, d, int(a), int(b), _TOUCH, None) < _TOUCH
                for a in self.finger_geoms[k]
                for b in self.object_geoms
            )
        return touching, deepest

    def _drive(self, qpos: np.ndarray, qvel: np.ndarray | float) -> None:
        """Set the hand's free joint to a (7,) pose and a (6,) velocity (linear world, angular body)."""
        self.data.qpos[self.hand_q : self.hand_q + 7] = qpos
        self.data.qvel[self.hand_v : self.hand_v + 6] = qvel

    def frame(self, body: int) -> np.ndarray:
        """(4, 4) world_from_body; for the object, world_from_mesh."""
        out = _matrix(self.data.xpos[body], self.data.xquat[body])
        if body == self.object_body:
            out[:3, 3] -= out[:3, :3] @ self.com
        return out

    def place(self, world_from_mesh: np.ndarray) -> float:
        """Reset the world with the open hand at its start and the object at world_from_mesh; the deepest
        overlap of the hand with the object's hulls there (0 when apart, negative when overlapping)."""
        mj, m, d = self.mj, self.model, self.data
        mj.mj_resetData(m, d)
        m.opt.gravity[:] = 0.0
        d.qpos[self.object_q : self.object_q + 3] = (
            world_from_mesh[:3, :3] @ self.com + world_from_mesh[:3, 3]
        )
        d.qpos[self.object_q + 3 : self.object_q + 7] = _wxyz(world_from_mesh[:3, :3])
        for q in self.finger_q:
            d.qpos[q] = self.hand.open_position
        self._drive(self.rest_q, 0.0)
        mj.mj_forward(m, d)
        return self.contacts()[1]

    def run(self, world_from_mesh: np.ndarray) -> TrialRecord:
        mj, m, d, trial = self.mj, self.model, self.data, self.trial
        start = time.perf_counter()
        record = TrialRecord()
        record.start_collision = self.place(world_from_mesh) < -_START_OVERLAP
        rest = self.rest_q
        # Close: both fingers at close_speed towards the closed position, with gravity off.
        sign = -1.0 if self.hand.closed_position < self.hand.open_position else 1.0
        d.ctrl[:] = sign * self.force
        m.dof_damping[self.object_v : self.object_v + 6] = self.closing_damping
        stalled, steps = 0, 0
        for steps in range(1, int(math.ceil(trial.close_timeout / trial.time_step)) + 1):
            self._drive(rest, 0.0)
            mj.mj_step(m, d)
            slow = all(abs(d.qvel[v]) < _STALL_SHARE * trial.close_speed for v in self.finger_v)
            stalled = stalled + 1 if slow else 0
            if stalled >= _STALL_STEPS and steps > _STALL_STEPS:
                break
        m.dof_damping[self.object_v : self.object_v + 6] = 0.0
        # Full force can push the fingers a little past their (soft) limit when nothing stops them.
        travel = sum(max((d.qpos[q] - self.hand.closed_position) * -sign, 0.0) for q in self.finger_q)
        record.width = float(travel)
        record.steps = steps
        touching, _ = self.contacts()
        record.contact[0] = touching
        record.closed = bool(touching.all()) and record.width > _EMPTY_WIDTH
        if not record.closed:
            record.seconds = time.perf_counter() - start
            return record
        hand_c, obj_c = self.frame(self.hand_root), self.frame(self.object_body)
        centre = hand_c @ np.array([0.0, 0.0, self.hand.tcp_depth, 1.0])
        held = np.linalg.solve(obj_c, centre)
        # Gravity along the approach (world -z): settle, lift, shake, hold.
        m.opt.gravity[:] = (0.0, 0.0, -9.81)
        dt = trial.time_step
        for _ in range(int(round(trial.settle_time / dt))):
            self._drive(rest, 0.0)
            mj.mj_step(m, d)
            steps += 1
        for i in range(len(self.path_q)):
            self._drive(self.path_q[i], self.path_v[i])
            mj.mj_step(m, d)
            steps += 1
            if i + 1 == self.lift_steps:
                record.contact[1], _ = self.contacts()
                if not record.contact[1].any():
                    break
        mj.mj_forward(m, d)
        record.contact[2], _ = self.contacts()
        record.steps = steps
        hand_e, obj_e = self.frame(self.hand_root), self.frame(self.object_body)
        point = np.linalg.solve(hand_e, obj_e @ held)[:3]
        record.slip = float(np.linalg.norm(point - [0.0, 0.0, self.hand.tcp_depth]))
        relative_c = hand_c[:3, :3].T @ obj_c[:3, :3]
        relative_e = hand_e[:3, :3].T @ obj_e[:3, :3]
        record.turn_deg = float(np.degrees(Rotation.from_matrix(relative_e @ relative_c.T).magnitude()))
        com_world = obj_e @ np.append(self.com, 1.0)
        record.com_in_hand = np.linalg.solve(hand_e, com_world)[:3]
        record.passed = bool(record.contact[2].all())
        record.seconds = time.perf_counter() - start
        return record


def _run_chunk(args: tuple[str, np.ndarray, np.ndarray, list[np.ndarray], float, float | None,
                           MujocoTrial, np.ndarray]) -> list[TrialRecord]:  # fmt: skip
    """Trials of a chunk of poses in one process (the unit of work of the process pool)."""
    name, vertices, faces, hulls, mu, mass, trial, poses = args
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    world = _World(hand_model(name), hulls, mesh, mu, mass, trial)
    out = []
    for pose in poses:
        check_budget()
        out.append(world.run(_WORLD_FROM_HAND0 @ np.linalg.inv(pose)))
    return out


def start_collisions(
    mesh: trimesh.Trimesh, poses: np.ndarray, hand: str, trial: MujocoTrial | None = None
) -> np.ndarray:
    """(k,) bool: the open hand at each (4, 4) mesh_from_gripper pose overlaps the object's collision hulls
    by more than half a millimetre (the check a trial starts with, without running it)."""
    trial = trial or MujocoTrial()
    hulls = collision_hulls(mesh, trial.decomposition_threshold)
    world = _World(hand_model(hand), hulls, mesh, 1.0, None, trial)
    poses = np.asanyarray(poses, dtype=np.float64)
    return np.array([world.place(_WORLD_FROM_HAND0 @ np.linalg.inv(p)) < -_START_OVERLAP for p in poses])


def default_workers() -> int:
    """Processes to spread trials over: the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def simulate_grasps(
    mesh: trimesh.Trimesh,
    poses: np.ndarray,
    hand: str,
    mu: float,
    *,
    rng: np.random.Generator | Sequence[np.random.Generator],
    mass: float | None = None,
    trial: MujocoTrial | None = None,
    workers: int | None = 1,
    cache_dir: Path | None = None,
) -> SimulationResult:
    """SimulationResult of the MuJoCo trial of (k, 4, 4) mesh_from_gripper poses on the mesh, in order.

    hand: a hand gtp.hand_mjcf can build ("franka"). mu: the object's friction coefficient. mass: the
    object's mass in kg (None: trial.density times the mesh's volume). rng: execution noise as in
    gtp.simulation.simulate_grasps. workers: processes to spread the trials over (None: every core this
    process may use); a trial's outcome does not depend on the process it ran in or on the other trials.
    """
    trial = trial or MujocoTrial()
    poses = np.asanyarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses must be (k, 4, 4) gripper poses, got shape {poses.shape}")
    if not mu >= 0:
        raise ValueError(f"mu must be a friction coefficient >= 0, got {mu}")
    if mass is not None and not mass > 0:
        raise ValueError(f"mass must be positive (kg), got {mass}")
    _mujoco()
    hand_model(hand)  # fails early for a hand without a model
    noisy = noisy_poses(poses, trial.pose_noise_m, trial.pose_noise_deg, trial.pose_noise_pivot, rng)
    start = time.perf_counter()
    cache_file_count = (
        len(list((cache_dir or _cache_dir()).glob("*.npz"))) if (cache_dir or _cache_dir()).exists() else 0
    )
    hulls = collision_hulls(mesh, trial.decomposition_threshold, cache_dir)
    decomposed = time.perf_counter()
    fresh = len(list((cache_dir or _cache_dir()).glob("*.npz"))) > cache_file_count
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    count = workers if workers is not None else default_workers()
    # A process costs about a second to start (imports): each one gets at least _MIN_PER_PROCESS trials.
    count = max(1, min(count, len(noisy) // _MIN_PER_PROCESS))
    chunks = [c for c in np.array_split(noisy, count) if len(c)]
    jobs = [(hand, vertices, faces, hulls, float(mu), mass, trial, c) for c in chunks]
    if len(jobs) <= 1:
        records = [r for job in jobs for r in _run_chunk(job)]
    else:
        with ProcessPoolExecutor(len(jobs), mp_context=get_context("spawn")) as pool:
            records = [r for part in pool.map(_run_chunk, jobs) for r in part]
    done = time.perf_counter()
    timing = {
        "decomposition": (decomposed - start) * 1e3 if fresh else 0.0,
        "simulate": (done - decomposed) * 1e3,
        "total": (done - start) * 1e3,
    }
    return gather_trials(records, len(hulls), timing)


def trial_of(test: ShakeTest | None) -> MujocoTrial:
    """The MuJoCo trial with a PyBullet ShakeTest's grip force (its default, the rated force, maps to the
    trial's own default grip), density and execution noise (the rest of the ShakeTest describes PyBullet's
    world and does not carry over)."""
    if test is None:
        return MujocoTrial()
    return MujocoTrial(
        close_force=ACRONYM_GRIP_FORCE if test.close_force is None else test.close_force,
        density=test.density,
        pose_noise_m=test.pose_noise_m,
        pose_noise_deg=test.pose_noise_deg,
        pose_noise_pivot=test.pose_noise_pivot,
    )
