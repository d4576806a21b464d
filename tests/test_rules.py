"""The warning rule engine: levels, each rule's thresholds, pluggability, the noise band."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gprwarn.core import (
    Finding,
    H1DropRule,
    Level,
    NoiseBand,
    Observation,
    Reference,
    WarningSettings,
    build_rules,
    evaluate,
    lookback,
    register_rule,
    unregister_rule,
    worst,
)
from gprwarn.noise import estimate_noise_band

BAND = NoiseBand(
    sigma=0.02,
    drop_mean=0.0,
    drop_std=0.0015,
    drop_low=-0.006,
    drop_high=0.006,
    count_mean=8.0,
    count_std=0.5,
    count_high=10.0,
    samples=64,
)
REF = Reference(
    time_ns=0, h1_longest_length=20.0, h1_count=8.0, sigma=0.02, n_region=42, band=BAND
)


def _obs(
    length: float, *, count: float = 8.0, sigma: float | None = 0.02, missing: int = 0, t: int = 0
) -> Observation:
    return Observation(t, {"h1_longest_length": length, "h1_count": count}, sigma, missing, 42)


def _level(history, index=-1, settings=None):
    rules = build_rules(settings or WarningSettings())
    return evaluate(rules, REF, history, index % len(history))


def test_levels_are_plugin_exit_codes_and_worst_orders_them():
    assert [int(x) for x in (Level.OK, Level.WARNING, Level.CRITICAL, Level.UNKNOWN)] == [
        0,
        1,
        2,
        3,
    ]
    assert worst([]) == Level.OK
    assert worst([Level.OK, Level.UNKNOWN]) == Level.UNKNOWN
    assert worst([Level.UNKNOWN, Level.WARNING]) == Level.WARNING
    assert worst([3, 2, 1, 0]) == Level.CRITICAL


@given(st.floats(-0.05, 0.2))
def test_drop_rule_thresholds(drop):
    length = 20.0 * (1.0 - drop)
    verdict = _level([_obs(length)])
    relative = (20.0 - length) / 20.0  # recomputed from the length, as the rule sees it
    if relative > 3 * 0.006:
        assert verdict.level == Level.CRITICAL
    elif relative > 0.006:
        assert verdict.level == Level.WARNING
    else:
        assert verdict.level == Level.OK and verdict.findings == ()
    if verdict.findings:
        assert verdict.findings[0].rule == "h1_drop"
        assert f"{relative:.2%}" in verdict.findings[0].reason


def test_band_scales_with_the_epochs_uncertainty():
    low, high = BAND.drop_bounds(0.04)
    assert (low, high) == pytest.approx((-0.012, 0.012))
    assert BAND.drop_bounds(0.01) == pytest.approx((-0.003, 0.003))
    assert BAND.drop_bounds(None) == (BAND.drop_low, BAND.drop_high)
    # A drop inside the wider band of a noisier epoch is not a warning.
    assert _level([_obs(20.0 * (1 - 0.01), sigma=0.04)]).level == Level.OK
    assert _level([_obs(20.0 * (1 - 0.01), sigma=0.02)]).level == Level.WARNING


@pytest.mark.parametrize(("same_blocks_std", "widen"), [(None, 1.0), (0.001, 1.0), (0.003, 2.0)])
def test_a_gappy_epochs_band_on_its_blocks_only_ever_widens(same_blocks_std, widen):
    from gprwarn.core import SAME_BLOCKS_DROP_STD, drop_band

    obs = _obs(20.0 * (1 - 0.009), missing=4)
    if same_blocks_std is not None:
        obs.features[SAME_BLOCKS_DROP_STD] = same_blocks_std
    low, high = drop_band(REF, obs)
    assert (low, high) == pytest.approx((-0.006 * widen, 0.006 * widen))
    # 0.9 % is beyond the site's band (0.6 %), inside the one twice as wide.
    expected = Level.OK if widen > 1.5 else Level.WARNING
    assert evaluate(build_rules(WarningSettings()), REF, [obs], 0).level == expected


def test_no_uncertainty_means_unknown_not_a_guess():
    ref = Reference(0, 20.0, 8.0, None, 42, None)
    verdict = evaluate(build_rules(WarningSettings()), ref, [_obs(15.0, sigma=None)], 0)
    assert verdict.level == Level.UNKNOWN and "position_sigma" in verdict.reason


def test_a_closed_hole_is_critical():
    assert _level([_obs(math.nan)]).level == Level.CRITICAL


def test_trend_rule_needs_growth_beyond_the_band_for_three_epochs():
    beyond = [20 * (1 - d) for d in (0.008, 0.010, 0.012)]  # all WARNING by the drop alone
    history = [_obs(x, t=i) for i, x in enumerate(beyond)]
    assert [_level(history, i).level for i in range(3)] == [Level.WARNING] * 2 + [Level.CRITICAL]
    assert _level(history).findings[0].rule == "h1_trend"
    flat = [_obs(x, t=i) for i, x in enumerate([beyond[0], beyond[2], beyond[1]])]
    assert _level(flat).level == Level.WARNING
    settings = WarningSettings(trend_epochs=4)
    assert _level(history, settings=settings).level == Level.WARNING
    assert lookback(build_rules(settings)) == 3


def test_coverage_rule_stops_the_others():
    verdict = _level([_obs(10.0, missing=11)])  # 11/42 > 25 %
    assert verdict.level == Level.UNKNOWN
    assert [f.rule for f in verdict.findings] == ["coverage"]
    assert _level([_obs(10.0, missing=10)]).level == Level.CRITICAL


def test_hole_count_rule_is_opt_in():
    assert _level([_obs(20.0, count=30)]).level == Level.OK
    verdict = _level([_obs(20.0, count=14)], settings=WarningSettings(count_margin=3))
    assert verdict.level == Level.WARNING and verdict.findings[0].rule == "h1_count"
    assert _level([_obs(20.0, count=13)], settings=WarningSettings(count_margin=3)).level == 0


def test_settings_round_trip_and_reject_unknown_keys():
    s = WarningSettings(band_z=3.5, stale_after_s=86400.0)
    assert WarningSettings.from_dict(s.to_dict()) == s
    with pytest.raises(ValueError, match="bogus"):
        WarningSettings.from_dict({"bogus": 1})
    assert Reference.from_dict(REF.to_dict()) == REF
    finding = Finding("r", Level.WARNING, "why", 1.0, 0.5)
    assert Finding.from_dict(finding.to_dict()) == finding


@dataclass(frozen=True)
class _ModelRule:
    """Stands in for the learned model of issue 6: a rule on any stored feature."""

    name: str = "model"
    lookback: int = 0

    def evaluate(self, reference, history, index):
        if history[index].features["h1_count"] > 12:
            return Finding(self.name, Level.CRITICAL, "the model says collapse")
        return None


def test_a_new_rule_joins_by_registration():
    register_rule("stand_in", lambda settings: _ModelRule())
    try:
        with pytest.raises(ValueError, match="already"):
            register_rule("stand_in", lambda settings: _ModelRule())
        verdict = _level([_obs(20.0, count=13)])
        assert verdict.level == Level.CRITICAL and verdict.findings[0].rule == "model"
    finally:
        unregister_rule("stand_in")
    assert _level([_obs(20.0, count=13)]).level == Level.OK


def _ring_cloud(seed: int = 0) -> np.ndarray:
    """Three rings of blocks around a 20 m opening (spacing ~5 m)."""
    rng = np.random.default_rng(seed)
    points = []
    for radius, n in ((11.0, 14), (16.0, 20), (21.0, 26)):
        a = np.linspace(0, 2 * np.pi, n, endpoint=False) + rng.uniform(0, 0.2)
        points.append(radius * np.c_[np.cos(a), np.sin(a)])
    return np.vstack(points)


def test_noise_band_covers_independent_remeasurements():
    """The band from perturbing one measured reference contains fresh measurements' drops.

    Independently of the estimator: measure the same rock many times with
    noise sigma and compare each epoch's longest H1 bar with the first one.
    """
    from gprwarn.topology import barcodes, features

    truth, sigma = _ring_cloud(), 0.05
    rng = np.random.default_rng(42)
    measured = truth + rng.normal(0, sigma, truth.shape)
    band = estimate_noise_band(measured, sigma, samples=64, seed=1)
    ref = features(barcodes(measured))["h1_longest_length"]
    drops = np.array(
        [
            (
                ref
                - features(barcodes(truth + rng.normal(0, sigma, truth.shape)))[
                    "h1_longest_length"
                ]
            )
            / ref
            for _ in range(100)
        ]
    )
    outside = np.mean((drops > band.drop_high) | (drops < band.drop_low))
    assert outside <= 0.02
    # The samples spread like the difference of two measurements: sqrt(2) times one's.
    assert 1.0 < band.drop_std / drops.std() < 2.0
    assert band.drop_high == pytest.approx(4 * band.drop_std)


def test_noise_band_scales_with_sigma_and_vanishes_without_noise():
    cloud = _ring_cloud(1)
    small = estimate_noise_band(cloud, 0.01, samples=32)
    large = estimate_noise_band(cloud, 0.04, samples=32)
    ratio = (large.drop_high - large.drop_low) / (small.drop_high - small.drop_low)
    assert 2.5 < ratio < 6.0  # linear in sigma: 4 expected
    tiny = estimate_noise_band(cloud, 1e-7, samples=8)
    assert max(abs(tiny.drop_low), abs(tiny.drop_high)) < 1e-5


def test_drop_rule_name_and_factor():
    rule = H1DropRule(critical_factor=2.0)
    finding = rule.evaluate(REF, [_obs(20 * (1 - 0.013))], 0)
    assert finding.level == Level.CRITICAL and finding.threshold == pytest.approx(0.012)


def test_a_gappy_epoch_after_an_alarm_keeps_the_alarm():
    from gprwarn.core import hold

    gappy = _level([_obs(10.0, missing=30)])
    assert gappy.level == Level.UNKNOWN
    for previous in (Level.WARNING, Level.CRITICAL):
        held = hold(gappy, previous)
        assert held.level == previous and held.findings[0].rule == "coverage"
        assert f"{previous.name} held" in held.findings[0].reason
    assert hold(gappy, Level.OK).level == Level.UNKNOWN
    assert hold(gappy, None).level == Level.UNKNOWN
    fine = _level([_obs(20.0)])
    assert hold(fine, Level.CRITICAL) == fine  # a usable epoch speaks for itself
