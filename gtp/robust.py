"""Robust grasp quality: the probability of force closure under pose and friction noise (Dex-Net 1.0 style).

For each grasp the gripper pose relative to the object is perturbed (equivalent to perturbing the object's
pose), the jaws are closed again along the perturbed closing axis with rays, and friction is drawn around
its nominal value; robust quality is the share of samples that end in force closure (gtp.grasps quality
> 0 at the sampled friction). All k x s samples are cast as one ray batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from gtp.grasps import grasp_quality
from gtp.gripper import Gripper
from gtp.poses import close_on_axes, grasp_centres
from gtp.rays import RayCaster


@dataclass(frozen=True)
class RobustModel:
    """The noise model behind robust quality; every default is documented here and only here.

    n_samples         : Monte-Carlo samples per grasp (48: the estimate's standard error is at most 0.072)
    translation_sigma : metres, per axis, isotropic Gaussian shift of the grasp centre (3 mm: a good
                        depth-camera object pose estimate)
    rotation_sigma    : radians, per axis of an isotropic Gaussian rotation vector (3 degrees), applied
                        about the grasp centre so the estimate does not depend on where the mesh's origin is
    mu_sigma          : relative standard deviation of friction: mu ~ N(mu, (mu_sigma * mu)^2) (0.1)
    mu_min            : sampled friction is clipped below at this (0.05), so a cone never closes entirely
    """

    n_samples: int = 48
    translation_sigma: float = 0.003
    rotation_sigma: float = float(np.deg2rad(3.0))
    mu_sigma: float = 0.1
    mu_min: float = 0.05

    def __post_init__(self) -> None:
        if self.n_samples < 1:
            raise ValueError(f"RobustModel n_samples must be at least 1, got {self.n_samples}")
        if min(self.translation_sigma, self.rotation_sigma, self.mu_sigma, self.mu_min) < 0:
            raise ValueError("RobustModel sigmas and mu_min must be non-negative")

    @classmethod
    def nominal(cls) -> RobustModel:
        """No noise: robust quality is 1 exactly where the jaws closed along the pose reach force closure."""
        return cls(n_samples=1, translation_sigma=0.0, rotation_sigma=0.0, mu_sigma=0.0)


def perturb_jaw_lines(
    centres: np.ndarray, axes: np.ndarray, model: RobustModel, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """(k, s, 3) perturbed grasp centres and (k, s, 3) unit closing axes for k nominal lines.

    centres, axes : (k, 3) float
    """
    k, s = len(centres), model.n_samples
    shift = rng.normal(0.0, 1.0, (k, s, 3)) * model.translation_sigma
    turn = Rotation.from_rotvec(rng.normal(0.0, 1.0, (k * s, 3)) * model.rotation_sigma)
    new_axes = turn.apply(np.repeat(axes, s, axis=0)).reshape(k, s, 3)
    return centres[:, None] + shift, new_axes / np.linalg.norm(new_axes, axis=2, keepdims=True)


def robust_quality(
    caster: RayCaster,
    gripper: Gripper,
    poses: np.ndarray,
    mu: float,
    rng: np.random.Generator,
    model: RobustModel | None = None,
) -> np.ndarray:
    """(k,) float in [0, 1]: share of noisy re-closures of k gripper poses that reach force closure.

    poses : (k, 4, 4) float mesh_from_gripper; the jaws close along each pose's x axis through its grasp
    centre. Deterministic for a given rng state.
    """
    model = model or RobustModel()
    poses = np.asanyarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    k, s = len(poses), model.n_samples
    if k == 0:
        return np.zeros(0)
    centres, axes = perturb_jaw_lines(grasp_centres(gripper, poses), poses[:, :3, 0], model, rng)
    mus = np.maximum(model.mu_min, mu * (1.0 + model.mu_sigma * rng.normal(0.0, 1.0, k * s)))
    closed, c1, f1, c2, f2 = close_on_axes(
        caster, centres.reshape(-1, 3), axes.reshape(-1, 3), gripper.max_opening / 2
    )
    normals = np.stack((caster.face_normals[f1], caster.face_normals[f2]), axis=1)  # (k s, 2, 3)
    contacts = np.nan_to_num(np.stack((c1, c2), axis=1))
    # quality at mu = inf is 1 - worst / (pi / 2): it recovers each sample's worst cone angle, which then
    # meets its own sampled friction (grasp_quality takes one mu for the whole batch).
    loose = grasp_quality(contacts, normals, np.inf)
    worst = (1.0 - loose) * (np.pi / 2)
    closure = closed & (loose > 0) & (worst < np.arctan(mus))
    return closure.reshape(k, s).mean(axis=1)
