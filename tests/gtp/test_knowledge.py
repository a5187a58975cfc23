"""The success estimate of a stored grasp and the prediction transfer carries (gtp.knowledge)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gtp.knowledge import (
    FALLBACK_PRIOR_MEAN,
    PRIOR_MEAN_LIMITS,
    PRIOR_STRENGTH,
    SHAKE_FEATURES,
    SuccessModel,
    fidelity_weight,
    predicted_success,
    shake_features,
    success_estimate,
    success_posterior,
)
from gtp.transfer import FAITHFUL_SHIFT_M, FAITHFUL_TURN_DEG


def test_an_untried_grasp_is_estimated_by_its_robust_quality() -> None:
    rq = np.array([0.2, 0.5, 0.9])
    np.testing.assert_allclose(success_estimate(np.zeros(3), np.zeros(3), rq), rq)
    assert success_estimate(0, 0, np.nan) == pytest.approx(FALLBACK_PRIOR_MEAN)
    # The prior stays a proper Beta at the ends of [0, 1].
    alpha, beta = success_posterior(0, 0, np.array([0.0, 1.0]))
    assert (alpha > 0).all() and (beta > 0).all()
    np.testing.assert_allclose(success_estimate(0, 0, np.array([0.0, 1.0])), PRIOR_MEAN_LIMITS)


def test_the_estimate_is_the_documented_posterior_mean() -> None:
    # Beta(2 * 0.8, 2 * 0.2) after 3 successes in 4 trials: (1.6 + 3) / (2 + 4).
    assert success_estimate(4, 3, 0.8) == pytest.approx((PRIOR_STRENGTH * 0.8 + 3) / (PRIOR_STRENGTH + 4))


def test_outcomes_pull_the_estimate_to_the_observed_rate() -> None:
    trials = np.array([0, 1, 10, 100, 10_000])
    estimate = success_estimate(trials, np.zeros_like(trials), 0.9)
    assert (np.diff(estimate) < 0).all(), "every failure lowers it"
    assert estimate[-1] < 1e-3
    assert success_estimate(10_000, 7_000, 0.1) == pytest.approx(0.7, abs=1e-3)


def test_successes_outside_zero_to_trials_are_refused() -> None:
    with pytest.raises(ValueError, match="between 0 and trials"):
        success_estimate(2, 3, 0.5)


def test_fidelity_weight_falls_from_one_to_zero_at_the_faithful_limits() -> None:
    turn = np.array([0.0, FAITHFUL_TURN_DEG / 2, FAITHFUL_TURN_DEG, 0.0, 0.0, 2 * FAITHFUL_TURN_DEG, np.nan])
    shift = np.array([0.0, 0.0, 0.0, FAITHFUL_SHIFT_M / 4, FAITHFUL_SHIFT_M, 0.0, np.nan])
    weight = fidelity_weight(turn, shift, np.ones(7, dtype=bool))
    np.testing.assert_allclose(weight, [1.0, 0.5, 0.0, 0.75, 0.0, 0.0, 0.0])
    assert (fidelity_weight(np.zeros(2), np.zeros(2), np.zeros(2, dtype=bool)) == 0).all(), "adapted"


def test_prediction_is_the_query_robust_quality_without_weighted_evidence() -> None:
    rq = np.array([0.3, 0.6, 0.95])
    trials, successes = np.array([0, 50, 50]), np.array([0, 50, 0])
    np.testing.assert_allclose(predicted_success(rq, trials, successes, np.array([1.0, 0.0, 0.0])), rq)


def test_a_faithful_source_with_many_trials_gives_its_success_rate() -> None:
    predicted = predicted_success(
        np.array([0.95, 0.1]), np.array([400, 400]), np.array([40, 360]), np.ones(2)
    )
    np.testing.assert_allclose(predicted, [0.1, 0.9], atol=0.01)
    # Half the fidelity counts the same outcomes half as much.
    half = predicted_success(np.array([0.95]), np.array([4]), np.array([0]), np.array([0.5]))
    assert half == pytest.approx(2 * 0.95 / (2 + 2))


@settings(max_examples=60, deadline=None)
@given(
    rq=st.floats(0, 1) | st.just(float("nan")),
    trials=st.integers(0, 1000),
    share=st.floats(0, 1),
    weight=st.floats(0, 1),
)
def test_prediction_lies_between_prior_and_observed_rate(rq, trials, share, weight) -> None:
    successes = int(round(share * trials))
    p = float(
        predicted_success(np.array([rq]), np.array([trials]), np.array([successes]), np.array([weight]))[0]
    )
    prior = float(np.clip(FALLBACK_PRIOR_MEAN if np.isnan(rq) else rq, *PRIOR_MEAN_LIMITS))
    rate = successes / trials if trials else prior
    assert 0.0 < p < 1.0
    assert min(prior, rate) - 1e-12 <= p <= max(prior, rate) + 1e-12


def test_a_given_prior_replaces_robust_quality_so_evidence_outranks_its_absence() -> None:
    # Robust quality sits near 1 for most grasps while about half of shake tests hold: with it as the
    # prior, a grasp that carries no evidence outranks one whose faithful source held 18 of 20. With the
    # stored trials' pooled rate as the prior the evidence wins, and the untried grasp gets the prior.
    rq = np.array([0.99, 0.99])
    trials, successes, weight = np.array([0, 20]), np.array([0, 18]), np.array([0.0, 0.6])
    by_robust = predicted_success(rq, trials, successes, weight)
    assert by_robust[0] > by_robust[1]
    pooled = predicted_success(rq, trials, successes, weight, prior=0.58)
    assert pooled[0] == pytest.approx(0.58)
    assert pooled[1] == pytest.approx((PRIOR_STRENGTH * 0.58 + 0.6 * 18) / (PRIOR_STRENGTH + 0.6 * 20))
    assert pooled[1] > pooled[0]


def test_a_success_model_recovers_which_feature_matters_and_is_deterministic() -> None:
    rng = np.random.default_rng(0)
    features = rng.normal(size=(400, 3))
    truth = 1.0 / (1.0 + np.exp(-(0.3 - 2.0 * features[:, 1])))  # only the second feature matters
    trials = np.full(400, 20)
    successes = rng.binomial(trials, truth)
    model = SuccessModel.fit(features, trials, successes)
    again = SuccessModel.fit(features, trials, successes)
    assert np.array_equal(model.weights, again.weights)
    assert model.weights[2] < -1.0 and abs(model.weights[1]) < 0.3 and abs(model.weights[3]) < 0.3
    assert np.corrcoef(model.predict(features), truth)[0, 1] > 0.97
    untried = SuccessModel.fit(features, np.r_[trials[:-1], 0], successes)  # a grasp never tried counts not
    assert np.allclose(untried.predict(features), model.predict(features), atol=0.02)
    with pytest.raises(ValueError, match="no grasp with a trial"):
        SuccessModel.fit(features, np.zeros(400), np.zeros(400))


def test_shake_features_measure_the_centre_of_mass_about_the_grasp_centre() -> None:
    pose = np.eye(4)
    pose[:3, 3] = [0.0, 0.0, -0.1]  # the grasp centre, 0.1 along the approach z, sits at the origin
    com = np.array([0.01, -0.02, 0.05])
    features = shake_features(pose[None], 0.1, 0.085, np.array([np.nan]), np.array([0.9]),
                              np.array([0.0425]), com, 0.4)  # fmt: skip
    row = dict(zip(SHAKE_FEATURES, features[0], strict=True))
    assert row["robust_quality"] == FALLBACK_PRIOR_MEAN and row["quality"] == 0.9
    assert np.allclose([row["lever_x"], row["lever_y"], row["lever_z"]], [0.01, 0.02, 0.05])
    assert row["mass"] == 0.4 and row["width_ratio"] == pytest.approx(0.5)
