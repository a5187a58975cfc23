"""What is known of a grasp beyond its geometry: a success estimate from trials, carried through transfer.

Success estimate of a stored grasp (GET /grasps/{id}): the mean of a Beta posterior over its outcomes,

    prior      Beta(a0, b0),  a0 = S * m,  b0 = S * (1 - m),  S = PRIOR_STRENGTH = 2
    m          the grasp's robust quality clipped to PRIOR_MEAN_LIMITS, or FALLBACK_PRIOR_MEAN (0.5) when it
               has none (grasps stored before v2)
    estimate   (a0 + successes) / (S + trials)

S = 2 makes the prior worth two trials: one real outcome moves a fresh grasp's estimate by a third of
the way to 0 or 1, ten outcomes dominate it. The clip keeps the prior a proper Beta (a0, b0 > 0).

Predicted success of a grasp returned by POST /transfer: the same posterior mean, on the query,

    predicted  (S * m_q + f * successes) / (S + f * trials)

with m_q the prior on the query (clipped the same way): the grasp's robust quality there, or a given
prior (the service's default is a SuccessModel's probability, below), and the source
grasp's outcomes counted as evidence discounted by the fidelity weight f in [0, 1]:

    f = clip(1 - max(turn_deg / FAITHFUL_TURN_DEG, shift_m / FAITHFUL_SHIFT_M), 0, 1)

1 where the landed grasp is the source grasp exactly as mapped through the part alignment, falling
linearly to 0 at the fidelity limits of gtp.transfer, and 0 for 'adapted' and 'planned' grasps (nothing
known of the source applies to them). So a grasp whose source was never tried, or that landed far from
it, is predicted by its robust quality on the query alone; many trials of a source it landed exactly on
give their success rate. A discounted ("power prior") update, not a model of how transfer fails.

How much evidence: one simulated trial per stored grasp moves its estimate by a third and cannot rank
grasps; `gtp simulate --trials K` with pose noise records K trials each. The formula and S were fixed
before the K-trial experiments ran; nothing here is fitted to them. What those experiments measured
(whether the carried outcomes predict fresh trials, and what SuccessModel adds) is recorded in
bench/results/knowledge.md.

SuccessModel, a ridge logistic regression of stored trials on shake_features (where the centre of mass
sits from the grasp centre along the gripper's axes, the object's mass, width over opening, robust
quality, quality), fitted without the query's object, is the service's prior mean of the prediction
(GTP_PRIOR=learned, service.app.success_model).
"""

from __future__ import annotations

import numpy as np

from gtp.transfer import FAITHFUL_SHIFT_M, FAITHFUL_TURN_DEG

# A tag of stored parts and grasps that transfer takes no grasps from.
AVOID_TAG = "avoid"
PRIOR_STRENGTH = 2.0
FALLBACK_PRIOR_MEAN = 0.5
PRIOR_MEAN_LIMITS = (0.01, 0.99)


def prior_mean(robust_quality: np.ndarray | float) -> np.ndarray:
    """(k,) float prior mean of success: robust quality clipped to PRIOR_MEAN_LIMITS, 0.5 where NaN."""
    rq = np.asarray(robust_quality, dtype=np.float64)
    return np.clip(np.where(np.isnan(rq), FALLBACK_PRIOR_MEAN, rq), *PRIOR_MEAN_LIMITS)


def success_posterior(
    trials: np.ndarray | int,
    successes: np.ndarray | int,
    robust_quality: np.ndarray | float,
    weight: np.ndarray | float = 1.0,
    strength: float = PRIOR_STRENGTH,
) -> tuple[np.ndarray, np.ndarray]:
    """(k,) alpha and (k,) beta of the Beta posterior: prior from robust quality, outcomes times weight.

    trials, successes : (k,) int outcomes, 0 <= successes <= trials
    robust_quality    : (k,) float in [0, 1], NaN where unknown (prior mean FALLBACK_PRIOR_MEAN)
    weight            : (k,) float in [0, 1], how much each outcome counts (the fidelity weight)
    """
    n = np.asarray(trials, dtype=np.float64)
    s = np.asarray(successes, dtype=np.float64)
    if np.any(s < 0) or np.any(s > n):
        raise ValueError("successes must lie between 0 and trials")
    w = np.clip(np.asarray(weight, dtype=np.float64), 0.0, 1.0)
    m = prior_mean(robust_quality)
    return strength * m + w * s, strength * (1.0 - m) + w * (n - s)


def success_estimate(
    trials: np.ndarray | int, successes: np.ndarray | int, robust_quality: np.ndarray | float
) -> np.ndarray:
    """(k,) float posterior mean of success of stored grasps (module docstring), in (0, 1)."""
    alpha, beta = success_posterior(trials, successes, robust_quality)
    return alpha / (alpha + beta)


def fidelity_weight(turn_deg: np.ndarray, shift_m: np.ndarray, faithful: np.ndarray) -> np.ndarray:
    """(k,) float in [0, 1]: 1 at zero turn and shift, 0 at the fidelity limits, 0 where not faithful.

    turn_deg, shift_m : (k,) float fidelity of landed grasps (NaN for planned grasps: weight 0)
    faithful          : (k,) bool the grasp carries its source's knowledge (origin 'transferred')
    """
    turn = np.asarray(turn_deg, dtype=np.float64) / FAITHFUL_TURN_DEG
    shift = np.asarray(shift_m, dtype=np.float64) / FAITHFUL_SHIFT_M
    weight = np.clip(1.0 - np.maximum(turn, shift), 0.0, 1.0)
    return np.where(np.asarray(faithful, dtype=bool) & np.isfinite(weight), weight, 0.0)


def predicted_success(
    robust_quality_query: np.ndarray,
    source_trials: np.ndarray,
    source_successes: np.ndarray,
    weight: np.ndarray,
    prior: float | np.ndarray | None = None,
) -> np.ndarray:
    """(k,) float in (0, 1): success predicted for grasps on the query (module docstring).

    robust_quality_query : (k,) float robust quality of each grasp as posed on the query
    source_trials, source_successes : (k,) int outcomes of each grasp's source (0 for planned grasps)
    weight               : (k,) float fidelity weight (fidelity_weight)
    prior                : the prior mean in place of robust quality: one for every grasp (for example
                           the stored grasps' pooled success rate) or (k,) one per grasp (for example a
                           SuccessModel's), or None
    """
    m = robust_quality_query if prior is None else prior  # a scalar prior broadcasts over the grasps
    alpha, beta = success_posterior(source_trials, source_successes, m, weight)
    return alpha / (alpha + beta)


# ---- a success model learned from stored trials ----------------------------------------------------
# What a grasp's features are, in this order (shake_features): the pose's robust quality and quality on
# its object, the lever arms (m) of the object's centre of mass about the grasp centre along the
# gripper's closing axis x, its y and its approach z (a top-down pick hangs the object along z and the
# shake turns it about x), the object's mass (kg) and the grasp's width over the gripper's opening.
SHAKE_FEATURES = ("robust_quality", "quality", "lever_x", "lever_y", "lever_z", "mass", "width_ratio")
MODEL_L2 = 1.0  # ridge on the standardised weights: about one trial's worth per weight


def shake_features(
    poses: np.ndarray,
    centre_depth: float,
    max_opening: float,
    robust_quality: np.ndarray,
    quality: np.ndarray,
    width: np.ndarray,
    com: np.ndarray,
    mass: float,
) -> np.ndarray:
    """(k, len(SHAKE_FEATURES)) float features of k posed grasps on one object.

    poses : (k, 4, 4) mesh_from_gripper; com : (3,) the object's centre of mass in the mesh frame and
    mass its mass (gtp.simulation.mass_properties); robust_quality, quality, width : (k,) float.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    centres = poses[:, :3, 3] + centre_depth * poses[:, :3, 2]
    offset = np.asarray(com, dtype=np.float64)[None] - centres
    levers = np.abs(np.einsum("kji,kj->ki", poses[:, :3, :3], offset))  # (k, 3) along x, y, z
    k = len(poses)
    return np.column_stack(
        [
            np.nan_to_num(np.asarray(robust_quality, dtype=np.float64), nan=FALLBACK_PRIOR_MEAN),
            np.asarray(quality, dtype=np.float64),
            levers,
            np.full(k, float(mass)),
            np.asarray(width, dtype=np.float64) / max(max_opening, 1e-9),
        ]
    )


class SuccessModel:
    """Logistic regression of a grasp's success on its features (shake_features), fitted to trial counts.

    Binomial log-likelihood of the stored (trials, successes) plus MODEL_L2 / 2 times the squared weights
    of the standardised features (a thousandth of it for the intercept, which keeps it finite when every
    trial failed or every one held), maximised by Newton's method (IRLS) from zero:
    deterministic, and a unique optimum since the penalty makes the problem strictly concave.
    """

    def __init__(self, mean: np.ndarray, scale: np.ndarray, weights: np.ndarray):
        self.mean, self.scale, self.weights = mean, scale, weights

    @classmethod
    def fit(
        cls, features: np.ndarray, trials: np.ndarray, successes: np.ndarray, l2: float = MODEL_L2
    ) -> SuccessModel:
        x = np.asarray(features, dtype=np.float64)
        n = np.asarray(trials, dtype=np.float64)
        s = np.asarray(successes, dtype=np.float64)
        tried = n > 0
        x, n, s = x[tried], n[tried], s[tried]
        if len(x) == 0:
            raise ValueError("no grasp with a trial to fit a success model to")
        mean = x.mean(axis=0)
        scale = np.where(x.std(axis=0) > 1e-12, x.std(axis=0), 1.0)
        design = np.column_stack([np.ones(len(x)), (x - mean) / scale])
        penalty = np.full(design.shape[1], float(l2))
        penalty[0] = 1e-3 * float(l2)  # barely there: only keeps the intercept finite when all fail or pass
        w = np.zeros(design.shape[1])
        for _ in range(100):
            p = 1.0 / (1.0 + np.exp(-(design @ w)))
            gradient = design.T @ (s - n * p) - penalty * w
            hessian = (
                (design * (n * p * (1.0 - p))[:, None]).T @ design + np.diag(penalty) + 1e-9 * np.eye(len(w))
            )
            step = np.linalg.solve(hessian, gradient)
            w = w + step
            if np.max(np.abs(step)) < 1e-10:
                break
        return cls(mean, scale, w)

    def predict(self, features: np.ndarray) -> np.ndarray:
        """(k,) float in (0, 1): the modelled success probability of k grasps' features."""
        x = (np.asarray(features, dtype=np.float64).reshape(-1, len(self.mean)) - self.mean) / self.scale
        return 1.0 / (1.0 + np.exp(-(self.weights[0] + x @ self.weights[1:])))
