"""The MuJoCo trial: the Franka Hand generated from its description, and outcomes a user can check by hand
(a box held at its centre stays when the pads' friction carries its weight through the shake and drops when
it cannot)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from gtp.gripper import FRANKA, ROBOTIQ_2F85
from gtp.simulation import ENGINES, resolve_engine, simulate_grasps

pytest.importorskip("mujoco", reason="the MuJoCo trial needs the sim extra")

from gtp.hand_mjcf import HANDS_DIR, HandUnavailable, franka_hand, hand_model  # noqa: E402
from gtp.trial_mujoco import MujocoTrial, start_collisions  # noqa: E402
from gtp.trial_mujoco import simulate_grasps as mujoco_trials  # noqa: E402

pytestmark = pytest.mark.skipif(
    not (HANDS_DIR / "franka_hand" / "franka_hand.xacro").exists(),
    reason=f"the Franka Hand's description is not in {HANDS_DIR}",
)

BOX = trimesh.creation.box(extents=(0.04, 0.04, 0.06))


def centred(depth: float = FRANKA.centre_depth) -> np.ndarray:
    """(1, 4, 4) mesh_from_gripper: the grasp centre at the box's centre, approach along its long side."""
    pose = np.eye(4)
    pose[2, 3] = -depth
    return pose[None]


def trial(mesh: trimesh.Trimesh, poses: np.ndarray, mu: float, mass: float, **kw):  # type: ignore[no-untyped-def]
    return mujoco_trials(mesh, poses, "franka", mu, rng=np.random.default_rng(0), mass=mass, **kw)


def test_the_hand_model_reads_the_franka_description() -> None:
    hand = franka_hand()
    assert hand.max_opening == pytest.approx(0.08)
    assert hand.tcp_depth == pytest.approx(0.1034)
    assert hand.finger_joints[1] in hand.equality and hand.finger_joints[0] in hand.equality
    # Four collision boxes per finger, as in franka_hand.xacro.
    assert hand.body.count('class="pad"') == 8
    with pytest.raises(ValueError, match="franka"):
        hand_model("robotiq-2f85-unknown")


def test_a_missing_description_says_where_it_looked(tmp_path) -> None:
    with pytest.raises(HandUnavailable, match="GTP_HANDS_DIR"):
        franka_hand(tmp_path)


def load(mass: float) -> float:
    """Newtons the pads must carry: the weight with the shake's peak acceleration along the approach."""
    t = MujocoTrial()
    return mass * (9.81 + (2 * math.pi * t.shake_frequency) ** 2 * t.shake_amplitude)


@pytest.mark.parametrize(
    ("mass", "mu"),
    [
        (0.2, 0.5),  # pads' friction 2 * 0.5 * 10 N = 10 N against 3.9 N
        (0.3, 1.0),
        (1.0, 0.5),  # 19 N against 10 N
        (0.2, 0.05),  # 1 N against 3.9 N
    ],
)
def test_a_box_held_at_its_centre_stays_exactly_when_friction_carries_it(mass, mu) -> None:
    force = MujocoTrial().grip_force("franka")
    assert force == 10.0  # the default trial's grip (ACRONYM's), not the hand's rated 70 N
    holds = 2 * mu * force > 1.5 * load(mass)
    assert holds or 2 * mu * force < load(mass) / 1.5  # every case is well clear of the line
    result = trial(BOX, centred(), mu, mass)
    assert bool(result.closed[0])
    assert not result.start_collision[0]
    assert result.width[0] == pytest.approx(0.04, abs=1e-3)  # the pads stop at the box's faces
    assert bool(result.passed[0]) is holds
    if holds:
        assert result.slip[0] < 5e-3 and result.turn_deg[0] < 2.0  # soft contacts creep a little at 10 N


def test_the_hand_closes_along_the_gripper_x_axis() -> None:
    # 2 cm thick along x, 10 cm long along y: the fingers close on the 2 cm; turned 90 degrees about the
    # approach, the 10 cm side does not fit the 8 cm opening and the open fingers already overlap it.
    slab = trimesh.creation.box(extents=(0.02, 0.1, 0.04))
    held = trial(slab, centred(), 0.5, 0.2)
    assert held.passed[0] and held.width[0] == pytest.approx(0.02, abs=1e-3)
    turned = centred() @ np.array(trimesh.transformations.rotation_matrix(math.pi / 2, [0, 0, 1]))
    assert start_collisions(slab, turned, "franka")[0]


def test_closing_on_nothing_is_not_closed_and_does_not_hold() -> None:
    far = centred()
    far[0, 0, 3] = 0.5  # the box half a metre beside the hand
    result = trial(BOX, far, 0.5, 0.2)
    assert not result.closed[0] and not result.passed[0]
    assert result.width[0] < 1e-3


def test_trials_are_deterministic_and_independent_of_batch_and_processes() -> None:
    rng = np.random.default_rng(3)
    poses = np.repeat(centred(), 4, axis=0)
    poses[:, :3, 3] += rng.uniform(-0.01, 0.01, (4, 3))
    noisy = MujocoTrial(pose_noise_m=0.004, pose_noise_deg=3.0)
    gens = [np.random.default_rng([7, i]) for i in range(4)]
    one = mujoco_trials(BOX, poses, "franka", 0.3, rng=gens, mass=1.0, trial=noisy)
    gens = [np.random.default_rng([7, i]) for i in range(4)]
    last = mujoco_trials(BOX, poses[3:], "franka", 0.3, rng=gens[3:], mass=1.0, trial=noisy)
    assert one.passed[3] == last.passed[0]
    assert one.slip[3] == pytest.approx(last.slip[0], abs=1e-12)


def test_engine_choice() -> None:
    assert ENGINES == ("mujoco", "pybullet")
    assert resolve_engine(None, FRANKA) == "mujoco"
    assert resolve_engine(None, ROBOTIQ_2F85) == "pybullet"  # no MuJoCo model of the 2F-85 linkage yet
    assert resolve_engine("pybullet", FRANKA) == "pybullet"
    with pytest.raises(ValueError, match="engine"):
        resolve_engine("flex", FRANKA)
    with pytest.raises(ValueError, match="franka"):
        simulate_grasps(BOX, centred(), ROBOTIQ_2F85, 0.5, rng=np.random.default_rng(0), engine="mujoco")


def test_mass_is_an_input_of_both_engines() -> None:
    for engine in ENGINES:
        light = simulate_grasps(
            BOX, centred(), FRANKA, 0.5, rng=np.random.default_rng(0), engine=engine, mass=0.2
        )
        heavy = simulate_grasps(
            BOX, centred(), FRANKA, 0.5, rng=np.random.default_rng(0), engine=engine, mass=20.0
        )
        assert light.passed[0] and not heavy.passed[0], engine
