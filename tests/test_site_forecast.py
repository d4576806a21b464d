"""A site's forecast: inverse velocity, the LS-SVM path judged by the rules, the store's copy."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from monitor_sites import epochs_of, site_survey

from gprwarn.core import H1DropRule, Level, NoiseBand, Observation, Reference, WarningSettings
from gprwarn.site.forecast import (
    DEFAULT_STEPS,
    LSSVM_HISTORY,
    METHODS,
    PENDING,
    SHIPPED,
    forecast_history,
    forecast_series,
    inverse_velocity,
    mark_pending,
    site_forecast,
    store_forecast,
    stored_forecast,
)
from gprwarn.site.ingest import STORED, ingest_file
from gprwarn.survey import write_survey

DAY_NS = 86_400 * 10**9
#: The drop band's upper edge of :func:`_reference`, and the drop rule's CRITICAL line.
BAND_HIGH = 0.02
CRITICAL_DROP = 3 * BAND_HIGH
FAST = WarningSettings(noise_samples=24)


def _reference(length: float = 10.0) -> Reference:
    band = NoiseBand(
        sigma=0.01,
        drop_mean=0.0,
        drop_std=0.005,
        drop_low=-BAND_HIGH,
        drop_high=BAND_HIGH,
        count_mean=1.0,
        count_std=0.5,
        count_high=2.0,
        samples=64,
    )
    return Reference(0, length, 1.0, 0.01, 42, band)


def _history(
    drops, *, convergence=None, noise: float = 1e-4, day_step: int = 1
) -> list[Observation]:
    """Epochs whose longest H1 bar has the given drops; movement where ``convergence`` is given."""
    out = []
    for i, d in enumerate(drops):
        movement = {}
        if convergence is not None:
            c = float(convergence[i])
            movement = {
                "move_unusable": 0.0,
                "move_convergence": c,
                "move_convergence_z": c / noise,
            }
        out.append(
            Observation(
                time_ns=i * day_step * DAY_NS,
                features={"h1_longest_length": 10.0 * (1 - d), "h1_count": 1.0},
                sigma=0.01,
                n_missing=0,
                n_region=42,
                movement=movement,
            )
        )
    return out


def _linear_inverse_velocity(a: float, b: float, n: int) -> np.ndarray:
    """Displacements at t = 0..n-1 whose velocities are exactly 1 / (a + b t) at t = 1..n-1."""
    t = np.arange(1, n)
    return np.concatenate([[0.001], 0.001 + np.cumsum(1.0 / (a + b * t))])


# ---------------------------------------------------------------- inverse velocity


def test_a_linear_inverse_velocity_gives_the_known_failure_time():
    # 1/v = 12 - t: failure at t = 12.
    x = _linear_inverse_velocity(12.0, -1.0, 9)
    fit = inverse_velocity(np.arange(9.0), x, np.full(9, 1e-6))
    assert fit.failure == pytest.approx(12.0, abs=1e-6)
    assert fit.low is not None and fit.high is not None
    assert fit.low <= 12.0 <= fit.high
    assert fit.velocity == pytest.approx(1.0 / (12 - 8))


def test_a_linear_inverse_velocity_in_days_gives_the_failure_date():
    # Epochs two days apart: 1/v = 30 - t (days per metre, t in days), failure on day 30.
    days = 2.0 * np.arange(8)
    v = 1.0 / (30.0 - days[1:])
    x = np.concatenate([[0.001], 0.001 + np.cumsum(v * 2.0)])
    fit = inverse_velocity(days, x, np.full(8, 1e-6))
    assert fit.failure == pytest.approx(30.0, abs=1e-6)


def test_constant_velocity_gives_no_failure_time():
    x = 0.001 + 0.01 * np.arange(10)
    fit = inverse_velocity(np.arange(10.0), x, np.full(10, 1e-4))
    assert fit.failure is None
    assert "not accelerating" in fit.reason


def test_a_velocity_within_its_noise_gives_no_failure_time():
    # Accelerating, but by far less than the noise: 0.1 mm per epoch against 10 mm.
    x = _linear_inverse_velocity(12.0, -1.0, 9) * 1e-3 + 0.001
    fit = inverse_velocity(np.arange(9.0), x, np.full(9, 0.01))
    assert fit.failure is None
    assert "within noise" in fit.reason


def test_the_velocity_noise_is_the_measurements_own():
    # Two measurements of standard deviation s: the difference has sd s (the reference cancels).
    x = 0.001 + 0.01 * np.arange(4)
    fit = inverse_velocity(np.arange(4.0), x, np.full(4, 0.002))
    assert fit.noise == pytest.approx(0.002)


# ---------------------------------------------------------------- the site's forecast


def test_too_few_epochs_give_no_number():
    # A flat drop: the naive trend sees no CRITICAL, and the LS-SVM needs 6 epochs.
    f = forecast_history(
        _reference(), _history([0.03, 0.03, 0.03, 0.03]), [H1DropRule()], level_now=Level.WARNING
    )
    assert f["critical_in"] is None
    assert f["steps"] == []
    assert f["reason"].startswith("too few epochs (4 stored, 6 needed)")


@pytest.mark.parametrize("epochs", [3, 10])
def test_a_critical_site_is_critical_in_0(epochs):
    drops = [0.001 + 0.01 * t for t in range(epochs)]
    f = forecast_history(_reference(), _history(drops), [H1DropRule()], level_now=Level.CRITICAL)
    assert (f["critical_in"], f["method"]) == (0, "observed")
    # What each method would have said is shown beside what was observed.
    assert set(f["methods"]) == set(METHODS)


def test_a_linear_drop_implies_the_level_the_drop_rule_gives_it():
    # Drop 0.1 % + 0.5 % per epoch: the forecaster's drift carries it on exactly, and the
    # drop rule's CRITICAL line (6 %) is first passed 3 epochs after the last (4.6 %).
    drops = [0.001 + 0.005 * t for t in range(10)]
    f = forecast_history(_reference(), _history(drops), [H1DropRule()], level_now=Level.WARNING)
    expected = [
        ("CRITICAL" if d > CRITICAL_DROP else "WARNING" if d > BAND_HIGH else "OK")
        for d in (drops[-1] + 0.005 * h for h in range(1, DEFAULT_STEPS + 1))
    ]
    assert [s["level"] for s in f["steps"]] == expected
    for h, step in enumerate(f["steps"], start=1):
        assert step["drop"]["value"] == pytest.approx(drops[-1] + 0.005 * h, abs=1e-9)
        assert step["critical_drop"] == pytest.approx(CRITICAL_DROP)
    assert f["methods"]["lssvm"]["critical_in"] == 3
    assert f["methods"]["naive"]["critical_in"] == 3
    assert f["methods"]["inverse_velocity"]["critical_in"] is None  # no movement stored
    assert f["methods"]["combination"]["critical_in"] == 3  # LS-SVM alone
    assert (f["critical_in"], f["method"]) == (3, SHIPPED)


def test_an_untracked_site_is_forecast_on_the_bars_death():
    """The same linear drop on an untracked site, whose hole is the longest bar's death.

    The birth moves about with the region's edge and the death is what the drop is
    read on: the forecast carries the death on, each predicted epoch's drop is the
    one the drop rule reads on it, and its level is that rule's. (Forecast on the
    length scale, each predicted epoch had no death and was judged OK.)
    """
    death_ref, births = 16.0, [5.0, 6.2, 4.4, 5.9, 5.1, 6.6, 4.8, 5.5, 6.0, 5.2]
    reference = dataclasses.replace(
        _reference(), block_tracking="none", h1_longest_death=death_ref
    )
    drops = [0.001 + 0.005 * t for t in range(10)]
    history = [
        dataclasses.replace(
            obs,
            features={
                "h1_longest_birth": b,
                "h1_longest_length": death_ref * (1 - d) - b,
                "h1_count": 1.0,
            },
        )
        for obs, d, b in zip(_history(drops), drops, births, strict=True)
    ]
    f = forecast_history(reference, history, [H1DropRule()], level_now=Level.WARNING)
    assert f["measure"] == "death"
    expected = [
        ("CRITICAL" if d > CRITICAL_DROP else "WARNING" if d > BAND_HIGH else "OK")
        for d in (drops[-1] + 0.005 * h for h in range(1, DEFAULT_STEPS + 1))
    ]
    assert [s["level"] for s in f["steps"]] == expected
    for h, step in enumerate(f["steps"], start=1):
        drop = drops[-1] + 0.005 * h
        assert step["drop"]["value"] == pytest.approx(drop, abs=1e-9)
        assert step["features"]["h1_longest_length"]["value"] == pytest.approx(
            death_ref * (1 - drop), abs=1e-9
        )
    assert f["methods"]["lssvm"]["critical_in"] == 3
    assert f["methods"]["naive"]["critical_in"] == 3


def test_no_forecast_feature_goes_below_zero():
    """A hole closing by a tenth of its length an epoch: carried on, it would pass zero."""
    drops = [0.1 * t + 0.002 * (-1) ** t for t in range(10)]
    f = forecast_history(_reference(), _history(drops), [H1DropRule()], level_now=Level.WARNING)
    for step in f["steps"]:
        for bounds in step["features"].values():
            assert all(v is None or v >= 0.0 for v in bounds.values())
        assert all(v is None or v <= 1.0 for v in step["drop"].values())
    assert f["steps"][-1]["features"]["h1_longest_length"]["value"] == 0.0  # closed


def test_a_quiet_site_is_not_critical_within_the_horizon():
    rng = np.random.default_rng(3)
    drops = rng.normal(0.0, 0.003, size=12)
    f = forecast_history(_reference(), _history(drops), [H1DropRule()], level_now=Level.OK)
    assert f["critical_in"] is None
    assert "within 5 epochs" in f["reason"]
    assert len(f["steps"]) == DEFAULT_STEPS


def test_the_inverse_velocity_on_the_movement_channel_gives_the_failure_epoch():
    # 1/v = 12 - epoch, measured to 0.1 mm: failure at epoch 12, the last is epoch 8.
    conv = _linear_inverse_velocity(12.0, -1.0, 9)
    f = forecast_history(
        _reference(),
        _history(np.zeros(9), convergence=conv, day_step=2),
        [H1DropRule()],
        level_now=Level.WARNING,
    )
    iv = f["methods"]["inverse_velocity"]
    assert iv["critical_in"] == 4
    assert iv["failure_in_days"] == pytest.approx(8.0, abs=1e-6)  # two days an epoch
    assert iv["velocity_noise"] == pytest.approx(1e-4, rel=1e-6)
    assert f["methods"]["combination"]["critical_in"] == 4
    assert f["critical_in"] == f["methods"][SHIPPED]["critical_in"]


def test_the_combination_is_the_earlier_of_two_methods():
    drops = [0.001 + 0.005 * t for t in range(9)]  # the drop rule: CRITICAL in 4 epochs
    conv = _linear_inverse_velocity(10.0, -1.0, 9)  # inverse velocity: failure in 2
    f = forecast_history(
        _reference(),
        _history(drops, convergence=conv),
        [H1DropRule()],
        level_now=Level.WARNING,
    )
    assert f["methods"]["lssvm"]["critical_in"] == 4
    assert f["methods"]["inverse_velocity"]["critical_in"] == 2
    combined = f["methods"]["combination"]
    assert combined["critical_in"] == 2 and "earlier" in combined["reason"]
    assert f["critical_in"] == f["methods"][SHIPPED]["critical_in"] == 4  # the drop's trend


@pytest.mark.slow
def test_the_intervals_hold_the_truth_at_about_their_nominal_rate():
    # A drop growing 0.4 % per epoch with Gaussian noise of 0.1 %: do the 90 % bounds
    # hold the next epochs' observed length about 90 % of the time?
    rng = np.random.default_rng(11)
    hits, total = 0, 0
    for _ in range(80):
        drops = 0.004 * np.arange(16) + rng.normal(0.0, 0.001, size=16)
        history = _history(drops[:12])
        for obs in history:
            del obs.features["h1_count"]  # one feature forecast: a fast test
        f = forecast_history(_reference(), history, [H1DropRule()], level_now=Level.WARNING)
        for step in f["steps"][:3]:
            truth = 10.0 * (1 - drops[11 + step["step"]])
            bound = step["features"]["h1_longest_length"]
            hits += bound["low"] <= truth <= bound["high"]
            total += 1
    assert 0.8 <= hits / total <= 0.98


def test_a_long_history_is_forecast_from_its_recent_epochs_alone():
    """A year of daily surveys: what happened months ago (a drop that came and went, a day
    the H1 count was not measured) changes nothing of the forecast, which is the one its
    last LSSVM_HISTORY epochs give alone."""
    t = np.arange(365)
    drops = np.where(t < 300, 0.02 * np.sin(t / 7.0) ** 2, 0.001 + 0.0004 * (t - 300))
    history = _history(drops)
    history[10].features["h1_count"] = math.nan
    whole = forecast_history(_reference(), history, [H1DropRule()], level_now=Level.WARNING)
    recent = forecast_history(
        _reference(), history[-LSSVM_HISTORY:], [H1DropRule()], level_now=Level.WARNING
    )
    assert whole["steps"] == recent["steps"]
    assert whole["methods"]["lssvm"]["models"] == recent["methods"]["lssvm"]["models"]
    assert "h1_count held" not in whole["methods"]["lssvm"]["models"]  # the old gap: nothing
    for h, step in enumerate(whole["steps"], start=1):  # the recent trend, carried on
        assert step["drop"]["value"] == pytest.approx(drops[-1] + 0.0004 * h, abs=1e-6)


def test_forecast_series_gives_the_band_of_one_feature():
    # nine epochs: the fewest from which the forecaster continues a trend (three origins)
    drops = [0.001 + 0.005 * t for t in range(9)]
    f = forecast_history(_reference(), _history(drops), [H1DropRule()], level_now=Level.WARNING)
    times, value, low, high = forecast_series(f)
    assert times == [(8 + h) * DAY_NS for h in range(1, 6)]  # a day an epoch after epoch 8
    assert all(lo <= v <= hi for v, lo, hi in zip(value, low, high, strict=True))
    _, drop, _, _ = forecast_series(f, "drop")
    assert drop == pytest.approx([drops[-1] + 0.005 * h for h in range(1, 6)], abs=1e-9)


# ---------------------------------------------------------------- the store


CLOSING = (0.0, 0.0, 0.0, 0.01, 0.02, 0.04, 0.08, 0.12, 0.18, 0.25, 0.35, 0.5)


def test_ingest_stores_the_forecast_with_the_latest_epoch_only(any_store, tmp_path):
    path = write_survey(site_survey(convergence=CLOSING), tmp_path / "closing.nc")
    assert ingest_file(any_store, path, settings=FAST).status == STORED
    summaries = any_store.summaries("site-a")
    assert all(s.forecast == {} for s in summaries[:-1])
    stored = stored_forecast(any_store, "site-a")
    assert stored is not None
    assert stored["origin_ns"] == summaries[-1].time_ns
    assert stored["epochs"] == len(CLOSING)
    # What the store holds is what the same history gives when computed afresh.
    assert stored == site_forecast(any_store, "site-a")


def test_an_older_epoch_ingested_late_leaves_no_stale_forecast(any_store, tmp_path):
    survey = site_survey(convergence=CLOSING)
    first, last, middle = (
        write_survey(epochs_of(survey, part), tmp_path / f"{name}.nc")
        for name, part in (("a", slice(0, 7)), ("b", slice(9, 12)), ("c", slice(7, 9)))
    )
    for path in (first, last):
        ingest_file(any_store, path, settings=FAST)
    before = stored_forecast(any_store, "site-a")
    assert before is not None and before["epochs"] == 10
    ingest_file(any_store, middle, settings=FAST)
    after = stored_forecast(any_store, "site-a")
    assert after is not None
    assert after["epochs"] == 12  # made from the history with the late epochs in it
    assert after["origin_ns"] == before["origin_ns"]  # still the latest epoch's


def test_a_forecast_is_stored_only_while_no_other_writer_changed_the_site(any_store, tmp_path):
    path = write_survey(site_survey(convergence=CLOSING[:8]), tmp_path / "a.nc")
    ingest_file(any_store, path, settings=FAST)
    with any_store.transaction("site-a"):
        mine = mark_pending(any_store, "site-a")
    # Until it is computed, the site shows no forecast, never the one before.
    assert stored_forecast(any_store, "site-a") is None
    with any_store.transaction("site-a"):
        theirs = mark_pending(any_store, "site-a")  # another ingest, committed after ours
    assert store_forecast(any_store, "site-a", mine) is False
    assert PENDING in any_store.summaries("site-a")[-1].forecast
    assert store_forecast(any_store, "site-a", theirs) is True
    assert stored_forecast(any_store, "site-a") is not None


def test_set_forecast_keeps_one_forecast_per_site(any_store, tmp_path):
    path = write_survey(site_survey(convergence=CLOSING[:6]), tmp_path / "a.nc")
    ingest_file(any_store, path, settings=FAST)
    times = [s.time_ns for s in any_store.summaries("site-a")]
    with any_store.transaction("site-a"):
        any_store.set_forecast("site-a", times[2], {"x": math.nan})
    got = [s.forecast for s in any_store.summaries("site-a")]
    assert [bool(g) for g in got] == [False, False, True, False, False, False]
    assert math.isnan(got[2]["x"])


def test_a_batch_forecasts_each_changed_site_once_after_its_last_file(store_url, tmp_path):
    from gprwarn.site.ingest import ingest_paths
    from gprwarn.store import open_store

    survey = site_survey(convergence=CLOSING)
    for name, part in (("a", slice(0, 5)), ("b", slice(5, 9)), ("c", slice(9, 12))):
        write_survey(epochs_of(survey, part), tmp_path / "files" / f"{name}.nc")
    results = ingest_paths(store_url, [tmp_path / "files"], settings=FAST)
    assert [r.status for r in results] == [STORED] * 3
    with open_store(store_url) as store:
        stored = stored_forecast(store, "site-a")
        assert stored is not None and stored["epochs"] == len(CLOSING)
        assert all(s.forecast == {} for s in store.summaries("site-a")[:-1])
