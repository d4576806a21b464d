"""FeatureForecaster: exact on trends it can represent, honest intervals, clear refusals."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gprwarn.forecast import (
    DAMPINGS,
    TREND_WEIGHTS,
    FeatureForecaster,
    _damped_filter,
    _damped_forward_errors,
    _damped_grid,
    _forward_errors,
    _select,
    min_epochs,
)

pytestmark = pytest.mark.usefixtures("single_threaded_blas")


def test_linear_trends_and_constants_are_continued_exactly():
    t = np.arange(16.0)
    history = np.column_stack([3.0 + 2.0 * t, np.full(16, 42.0), 21.8 - 0.25 * t])
    model = FeatureForecaster().fit(history)
    pred, lower, upper = model.predict(5, return_interval=True)
    future = np.arange(16.0, 21.0)
    expected = np.column_stack([3.0 + 2.0 * future, np.full(5, 42.0), 21.8 - 0.25 * future])
    np.testing.assert_allclose(pred, expected, rtol=1e-10, atol=1e-10)
    # a noise-free trend has zero leave-one-out error, so a zero-width interval
    np.testing.assert_allclose(upper - lower, 0.0, atol=1e-9)
    # the simplest exact explanations: a constant change, and no change
    assert model.chosen_[0] == "drift" and model.chosen_[1] == "persistence"
    assert model.drift_[0] == pytest.approx(2.0)


def test_selection_rules():
    simple = np.array([1.0, -1.0, 1.0, -1.0])  # mean square 1.0
    flexible = np.array([0.1, -0.1, 0.1, 1.9])  # mean square 0.91, its squares' SE 0.90
    assert _select([simple, flexible], "min") == 1
    assert _select([simple, flexible], "one_se") == 0
    tight = np.array([0.1, -0.1, 0.1, -0.1])  # mean square 0.01, SE 0: no simpler one is close
    assert _select([simple, tight], "one_se") == 1


@pytest.mark.parametrize(("kernel", "use_level"), [("linear", False), ("rbf", True)])
def test_forward_errors_equal_forecasts_refitted_on_the_past(kernel, use_level):
    candidate = kernel + ("+level" if use_level else "")
    rng = np.random.default_rng(7)
    levels = np.cumsum(rng.normal(0.2, 1.0, 14)) + np.sin(np.arange(14))
    lags = 2
    errors = _forward_errors(levels, lags, candidate, (0.1, 10.0, 1e3), None, window=4)
    expected = []
    for r in range(len(levels) - lags - 1 - 4, len(levels) - lags - 1):
        # sample r is the change after epoch r + lags: forecast it from the epochs up to there
        seen = levels[: r + lags + 1, None]
        model = FeatureForecaster(
            lags=lags,
            gammas=(0.1, 10.0, 1e3),
            kernels=(kernel,),
            use_level=use_level,
            naive=False,
            score="loo",
        ).fit(seen)
        expected.append(levels[r + lags + 1] - model.predict(1)[0, 0])
    np.testing.assert_allclose(errors, expected, rtol=1e-9, atol=1e-12)
    # the naive candidates: persistence predicts no change, drift the mean change so far
    changes = np.diff(levels)[lags:]
    origins = np.arange(len(changes) - 4, len(changes))
    persistence = _forward_errors(levels, lags, "persistence", (1.0,), None, window=4)
    drift = _forward_errors(levels, lags, "drift", (1.0,), None, window=4)
    np.testing.assert_array_equal(persistence, changes[origins])
    np.testing.assert_allclose(drift, [changes[r] - changes[:r].mean() for r in origins])


def test_a_drop_that_has_ended_is_not_carried_on():
    """A feature that fell during a collapse and has been flat for 5 epochs stays flat.

    Leave-one-out residuals, which look both ways in time, score the models
    that learnt the fall as well as persistence, and the smallest of them
    carries the fall on: the reason the forward score is the default.
    """
    carried = 0
    for seed in range(10):
        rng = np.random.default_rng(seed)
        fall = [12.7] * 6 + [12.3, 10.5, 6.7, 4.0, 3.2] + [3.0] * 10
        levels = np.array(fall) + rng.normal(0.0, 0.05, 21)
        history = levels[:16, None]
        pred = FeatureForecaster().fit(history).predict(5)[:, 0]
        assert np.abs(pred - levels[16:]).max() < 0.3
        old = FeatureForecaster(score="loo", selection="min").fit(history).predict(5)[:, 0]
        carried += np.abs(old - levels[16:]).max() >= 0.3
    assert carried >= 5  # the scenario does tell the two scores apart


def test_forward_score_needs_two_origins_and_falls_back_to_loo():
    rng = np.random.default_rng(2)
    history = np.cumsum(rng.normal(size=(7, 3)), axis=0)  # lags + 5 epochs: one origin
    forward = FeatureForecaster(selection="one_se").fit(history)
    loo = FeatureForecaster(score="loo", selection="one_se").fit(history)
    assert forward.chosen_ == loo.chosen_
    np.testing.assert_array_equal(forward.rmse_, loo.rmse_)


def test_paired_rule_keeps_persistence_below_three_origins():
    """An exact trend is continued from lags + 7 epochs (three origins), not before."""
    t = np.arange(12.0)
    trend = np.column_stack([3.0 + 2.0 * t, 21.8 - 0.25 * t**1.5])
    for n_epochs in (6, 7, 8):
        model = FeatureForecaster().fit(trend[:n_epochs])
        assert model.chosen_ == ["persistence", "persistence"]
        assert all(m is None for m in model.models_)
        # its interval is the scale of the changes it could not explain
        changes = np.diff(trend[:n_epochs], axis=0)[2:]
        np.testing.assert_allclose(model.rmse_, np.sqrt(np.mean(changes**2, axis=0)))
        np.testing.assert_array_equal(
            model.predict(3), np.repeat(trend[n_epochs - 1 : n_epochs], 3, 0)
        )
    model = FeatureForecaster().fit(trend[:9])
    assert model.chosen_[0] == "drift"
    np.testing.assert_allclose(model.predict(2)[:, 0], 3.0 + 2.0 * np.array([9.0, 10.0]))
    # the one-SE rule has no such floor: it keeps the exact drift from 8 epochs
    assert FeatureForecaster(selection="one_se").fit(trend[:8]).chosen_[0] == "drift"


def test_naive_candidates_can_be_switched_off():
    t = np.arange(12.0)
    model = FeatureForecaster(naive=False).fit((1.0 + 0.5 * t)[:, None])
    assert model.chosen_[0] in ("rbf", "rbf+level", "linear", "linear+level")
    np.testing.assert_allclose(model.predict(2)[:, 0], [7.0, 7.5], rtol=1e-9)


def test_learns_a_decaying_change_better_than_both_naive_baselines():
    # d_{t+1} = 0.7 d_t: the change shrinks geometrically, so the level levels off
    d = 2.0 * 0.7 ** np.arange(21)
    levels = 10.0 + np.concatenate([[0.0], np.cumsum(d)])[:21]
    history = levels[:, None]
    model = FeatureForecaster().fit(history[:16])
    pred = model.predict(5)[:, 0]
    truth = levels[16:]
    last = np.full(5, levels[15])
    linear = levels[15] + np.arange(1, 6) * (levels[15] - levels[14])
    err = np.abs(pred - truth).mean()
    assert err < 0.1 * np.abs(last - truth).mean()
    assert err < 0.1 * np.abs(linear - truth).mean()


def test_rolling_context_uses_new_epochs_without_refitting():
    t = np.arange(21.0)
    history = (5.0 - 0.5 * t)[:, None]
    model = FeatureForecaster().fit(history[:16])
    for end in range(16, 21):
        one = model.predict(1, context=history[:end])
        np.testing.assert_allclose(one, history[end : end + 1], rtol=1e-10)
    # context defaults to the training history
    np.testing.assert_array_equal(model.predict(2), model.predict(2, context=history[:16]))


def test_works_from_six_epochs_and_refuses_five():
    history = np.column_stack([np.arange(6.0), np.arange(6.0) ** 2])
    assert min_epochs(2) == 6
    pred = FeatureForecaster().fit(history).predict(3)
    assert pred.shape == (3, 2) and np.all(np.isfinite(pred))
    with pytest.raises(ValueError, match="at least 6 epochs, got 5: too few epochs"):
        FeatureForecaster().fit(history[:5])
    with pytest.raises(ValueError, match="at least 7 epochs"):
        FeatureForecaster(lags=3).fit(history)


def test_non_finite_history_names_the_feature_and_epoch():
    history = np.ones((10, 3))
    history[4, 2] = np.nan
    with pytest.raises(ValueError, match="feature 2 is nan at epoch 4"):
        FeatureForecaster().fit(history)


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"lags": 0}, "lags must be"),
        ({"coverage": 1.0}, "coverage must be"),
        ({"use_level": "yes"}, "use_level must be"),
        ({"kernels": ("poly",)}, "kernels must be"),
        ({"selection": "best"}, "selection must be"),
        ({"score": "aic"}, "score must be"),
        ({"window": 1}, "window must be"),
    ],
)
def test_bad_parameters_are_named(params, message):
    with pytest.raises(ValueError, match=message):
        FeatureForecaster(**params).fit(np.ones((8, 1)))


def test_bad_predict_arguments_are_named():
    model = FeatureForecaster().fit(np.cumsum(np.ones((8, 2)), axis=0))
    with pytest.raises(ValueError, match="steps must be"):
        model.predict(0)
    with pytest.raises(ValueError, match="context has 3 features"):
        model.predict(1, context=np.ones((5, 3)))
    with pytest.raises(ValueError, match="at least lags"):
        model.predict(1, context=np.ones((2, 2)))


def test_interval_coverage_on_random_walks():
    """The 90 % one-step interval of a Gaussian random walk covers about 90 % of outcomes."""
    hits = 0
    trials = 60
    for seed in range(trials):
        rng = np.random.default_rng(seed)
        walk = np.cumsum(rng.normal(0.3, 1.0, size=(41, 1)), axis=0)
        model = FeatureForecaster(kernels=("linear",), use_level=False).fit(walk[:40])
        _, lower, upper = model.predict(1, return_interval=True)
        hits += bool(lower[0, 0] <= walk[40, 0] <= upper[0, 0])
    # binomial(60, 0.9): 0.75..1.0 holds with probability > 0.999
    assert 0.75 <= hits / trials <= 1.0


def test_intervals_widen_with_the_horizon():
    rng = np.random.default_rng(5)
    walk = np.cumsum(rng.normal(size=(20, 2)), axis=0)
    pred, lower, upper = FeatureForecaster().fit(walk).predict(4, return_interval=True)
    width = upper - lower
    assert np.all(lower <= pred) and np.all(pred <= upper)
    np.testing.assert_allclose(width / width[0], np.sqrt(np.arange(1, 5))[:, None] * [1, 1])


@settings(max_examples=10, deadline=None)
@given(
    scale=st.floats(1e-3, 1e3),
    sign=st.sampled_from([-1.0, 1.0]),
    offset=st.floats(-1e4, 1e4),
    seed=st.integers(0, 1000),
)
def test_forecast_is_equivariant_to_affine_changes_of_units(scale, sign, offset, seed):
    scale *= sign
    rng = np.random.default_rng(seed)
    history = np.cumsum(rng.normal(size=(12, 1)), axis=0) + np.sin(np.arange(12))[:, None]
    base = FeatureForecaster().fit(history).predict(3)
    moved = FeatureForecaster().fit(history * scale + offset).predict(3)
    np.testing.assert_allclose((moved - offset) / scale, base, rtol=1e-6, atol=1e-6)


def _geometric_levels(ratio: float, n: int = 21) -> np.ndarray:
    """10 + sum of the changes 2 r^t: the level of a geometrically slowing trend."""
    changes = 2.0 * ratio ** np.arange(n - 1)
    return 10.0 + np.concatenate([[0.0], np.cumsum(changes)])


def test_damped_filter_is_exact_on_a_geometric_series_and_matches_holts_recursion():
    changes = np.diff(_geometric_levels(0.8))
    phi, beta = _damped_grid((0.5, 0.8), (0.25, 1.0))
    errors, trend = _damped_filter(changes, phi, beta)
    exact = np.isclose(phi, 0.8)
    np.testing.assert_allclose(errors[exact], 0.0, atol=1e-12)
    np.testing.assert_allclose(trend[exact], changes[-1], rtol=1e-12)
    # Holt's damped trend with alpha = 1, written out for one grid point
    b, expected = changes[0], []
    for d in changes[1:]:
        expected.append(d - 0.5 * b)
        b = 0.25 * d + 0.75 * 0.5 * b
    k = int(np.flatnonzero(np.isclose(phi, 0.5) & np.isclose(beta, 0.25))[0])
    np.testing.assert_allclose(errors[k], expected, rtol=1e-12)
    assert trend[k] == pytest.approx(b)


def test_damped_forward_errors_choose_the_damping_on_the_past_only():
    rng = np.random.default_rng(3)
    levels = _geometric_levels(0.7, 16) + rng.normal(0.0, 0.05, 16)
    changes = np.diff(levels)
    grid = _damped_grid(DAMPINGS, TREND_WEIGHTS)
    origins = [9, 11, 14]
    got = _damped_forward_errors(changes, *grid, origins)
    for value, i in zip(got, origins, strict=True):
        # brute force: refit the grid on the changes before i, forecast change i
        sse = []
        for p, w in zip(*grid, strict=True):
            e, _ = _damped_filter(changes[:i], np.array([p]), np.array([w]))
            sse.append(np.sum(e**2))
        p, w = grid[0][int(np.argmin(sse))], grid[1][int(np.argmin(sse))]
        _, b = _damped_filter(changes[:i], np.array([p]), np.array([w]))
        assert value == pytest.approx(changes[i] - p * b[0], rel=1e-12, abs=1e-14)


@pytest.mark.parametrize("ratio", [0.5, 0.8, 0.95])
def test_a_geometric_series_is_forecast_exactly_by_the_damped_trend(ratio):
    levels = _geometric_levels(ratio)
    model = FeatureForecaster().fit(levels[:16, None])
    assert model.chosen_ == ["damped"] and model.damping_[0] == pytest.approx(ratio)
    pred, lower, upper = model.predict(5, return_interval=True)
    np.testing.assert_allclose(pred[:, 0], levels[16:], rtol=1e-12)
    np.testing.assert_allclose(upper - lower, 0.0, atol=1e-9)
    # rolling: the fixed model continues any context of the same series exactly
    for end in range(16, 21):
        one = model.predict(1, context=levels[:end, None])
        assert one[0, 0] == pytest.approx(levels[end], rel=1e-12)


def test_a_slowing_trend_is_not_carried_on_at_full_speed():
    """A feature whose change shrinks by a fifth each epoch, with survey noise.

    The last value lags behind it; a drift or a linear model carries the early
    speed on. Over twenty noisy copies the forecaster's 5-step error is
    smaller than the last value's, and than the one-standard-error choice
    without the damped candidate, the default before it was offered.
    """
    errors = {"new": [], "old": [], "last": []}
    for seed in range(20):
        rng = np.random.default_rng(seed)
        levels = _geometric_levels(0.8) + rng.normal(0.0, 0.02, 21)
        truth = levels[16:]
        new = FeatureForecaster().fit(levels[:16, None]).predict(5)[:, 0]
        old = FeatureForecaster(selection="one_se", window=5, damped=False)
        old_pred = old.fit(levels[:16, None]).predict(5)[:, 0]
        errors["new"].append(np.abs(new - truth).mean())
        errors["old"].append(np.abs(old_pred - truth).mean())
        errors["last"].append(np.abs(levels[15] - truth).mean())
    mean = {k: float(np.mean(v)) for k, v in errors.items()}
    assert mean["new"] < 0.8 * mean["last"]
    assert mean["new"] < mean["old"]


def test_paired_rule_keeps_persistence_unless_the_gain_is_consistent():
    persistence = np.array([1.0, 1.0, 1.0, 1.0])
    lucky = np.array([0.0, 1.2, 0.0, 1.2])  # mean square 0.72 < 1; gains 1, -0.44: inconsistent
    steady = np.array([0.5, 0.6, 0.5, 0.6])  # gains 0.75, 0.64, 0.75, 0.64: mean 0.695, SE 0.032
    assert _select([persistence, lucky], "min") == 1
    assert _select([persistence, lucky], "paired", baseline=0) == 0
    assert _select([persistence, steady], "paired", baseline=0) == 1
    # relative gains: a slowing trend's large early errors do not decide alone
    shrinking = np.array([8.0, 4.0, 2.0, 1.0])
    assert _select([shrinking, 0.1 * shrinking], "paired", baseline=0) == 1
    # two origins: the gains' spread has one degree of freedom, so nothing is shown
    assert _select([persistence[:2], steady[:2]], "paired", baseline=0) == 0
    assert _select([persistence[:3], steady[:3]], "paired", baseline=0) == 1
    # an error where persistence was exact vetoes the change
    assert _select([np.array([1.0, 0.0]), np.array([0.1, 1e-3])], "paired", baseline=0) == 0
    # without a baseline (no persistence among the candidates) it is the one-SE rule
    assert _select([persistence, steady], "paired") == 1


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"dampings": (0.5, 1.0)}, "dampings must be"),
        ({"dampings": ()}, "dampings must be"),
        ({"trend_weights": (0.0,)}, "trend_weights must be"),
    ],
)
def test_bad_damped_grids_are_named(params, message):
    with pytest.raises(ValueError, match=message):
        FeatureForecaster(**params).fit(np.ones((8, 1)))
