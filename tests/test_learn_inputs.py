"""Model inputs: hand-computed values, the rule engine's window, scale and offset invariance,
and the ingest path they are computed through."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from monitor_sites import site_survey

from gprwarn.core import NoiseBand, Observation, Reference, WarningSettings
from gprwarn.learn.dataset import load_sequences
from gprwarn.learn.inputs import (
    COUNT_STD_FLOOR,
    DROP_STD_FLOOR,
    INPUT_NAMES,
    INPUT_SETS,
    TREND_EPOCHS,
    epoch_inputs,
    sequence_inputs,
)
from gprwarn.survey import write_survey

FAST = WarningSettings(noise_samples=16)


def _band(sigma=0.02, drop_std=0.01, count_std=1.0):
    return NoiseBand(sigma, 0.0, drop_std, -4 * drop_std, 4 * drop_std, 8.0, count_std, 12.0, 16)


def _reference(band=None, sigma=0.02):
    return Reference(
        time_ns=0,
        h1_longest_length=20.0,
        h1_count=8.0,
        sigma=sigma,
        n_region=40,
        band=band if band is not None else _band(),
        long_threshold=7.5,  # spacing 5 m
        filter_value=2.5,
    )


#: What the movement channel stores for an epoch that moved a little (version-2 inputs).
MOVED = {"move_convergence_z": 1.5, "move_max_z": 2.0, "move_max_z_limit": 5.0}


def _obs(length, count, *, t=0, sigma=0.02, h1_sum=30.0, h0_mean=5.0, missing=0, movement=MOVED):
    features = {
        "h1_longest_length": length,
        "h1_count": count,
        "h1_length_sum": h1_sum,
        "h0_finite_length_mean": h0_mean,
    }
    return Observation(t, features, sigma, missing, 40, movement=movement)


def squash(z):
    return math.copysign(math.log1p(abs(z)), z)


def test_names_and_shape():
    ref = _reference()
    x = epoch_inputs(ref, [_obs(20.0, 8.0)], 0)
    assert x.shape == (len(INPUT_NAMES),)


def test_reference_epoch_is_zero_change():
    ref = _reference()
    x = dict(zip(INPUT_NAMES, epoch_inputs(ref, [_obs(20.0, 8.0)], 0), strict=True))
    for name in ("drop_z", "count_z", "drop", "drop_z_trend1", "drop_z_trend2", "count_z_trend1"):
        assert x[name] == 0.0
    assert x["h1_sum_ratio"] == 30.0 / 20.0
    assert x["h1_count_ratio"] == 8.0 / 40
    assert x["h0_mean_ratio"] == 1.0
    assert x["missing_fraction"] == 0.0


def test_hand_computed_noise_scaling():
    """Drop 10 % at twice the reference's sigma: the band's std doubles (0.02), z = 5."""
    ref = _reference()
    history = [_obs(20.0, 8.0), _obs(19.0, 9.0, sigma=0.04), _obs(18.0, 11.0, sigma=0.04)]
    x = dict(zip(INPUT_NAMES, epoch_inputs(ref, history, 2), strict=True))
    assert x["drop"] == pytest.approx(0.1)
    assert x["drop_z"] == pytest.approx(squash(0.1 / 0.02))
    assert x["count_z"] == pytest.approx(squash(3.0 / 1.0))
    assert x["drop_z_trend1"] == pytest.approx(squash(5.0) - squash(0.05 / 0.02))
    assert x["drop_z_trend2"] == pytest.approx(squash(5.0))
    assert x["count_z_trend1"] == pytest.approx(squash(3.0) - squash(1.0))


def test_floors_without_band_or_noise():
    ref = dataclasses.replace(_reference(), band=None)
    x = dict(zip(INPUT_NAMES, epoch_inputs(ref, [_obs(19.0, 10.0)], 0), strict=True))
    assert x["drop_z"] == pytest.approx(squash(0.05 / DROP_STD_FLOOR))
    assert x["count_z"] == pytest.approx(squash(2.0 / COUNT_STD_FLOOR))
    tiny = _reference(band=_band(sigma=1e-9, drop_std=1e-12, count_std=0.0), sigma=1e-9)
    x = epoch_inputs(tiny, [_obs(19.0, 10.0, sigma=1e-9)], 0)
    assert np.all(np.isfinite(x))
    assert x[0] == pytest.approx(squash(0.05 / DROP_STD_FLOOR))


def test_no_h1_bar_is_a_closed_hole_and_no_features_is_nan():
    ref = _reference()
    closed = Observation(0, {"h1_longest_length": math.nan, "h1_count": 0.0}, 0.02, 0, 40)
    x = dict(zip(INPUT_NAMES, epoch_inputs(ref, [closed], 0), strict=True))
    assert x["drop"] == 1.0  # relative_drop: no finite bar left means the hole closed
    empty = Observation(0, {}, 0.02, 40, 40)
    assert not np.all(np.isfinite(epoch_inputs(ref, [empty], 0)))


def test_version_2_adds_the_movement_channel_in_noise_units():
    ref = _reference()
    history = [_obs(20.0, 8.0), _obs(19.0, 9.0)]
    x2 = dict(zip(INPUT_SETS[2], epoch_inputs(ref, history, 1, version=2), strict=True))
    x1 = epoch_inputs(ref, history, 1, version=1)
    assert len(x1) == len(INPUT_SETS[1]) == 10
    assert [x2[k] for k in INPUT_SETS[1]] == x1.tolist()  # version 1 is version 2's start
    assert x2["convergence_z"] == pytest.approx(squash(1.5))
    assert x2["max_move_ratio"] == pytest.approx(squash(2.0 / 5.0))


def test_no_movement_statistics_make_version_2_inputs_nan_and_version_1_unchanged():
    ref = _reference()
    unmeasured = [_obs(19.0, 9.0, movement={})]
    assert np.isnan(epoch_inputs(ref, unmeasured, 0, version=2)[-2:]).all()
    assert np.isfinite(epoch_inputs(ref, unmeasured, 0, version=1)).all()
    with pytest.raises(ValueError, match="input version"):
        epoch_inputs(ref, unmeasured, 0, version=3)


def test_the_rule_engines_window_gives_the_same_inputs():
    """The engine passes only ``lookback`` epochs before the evaluated one."""
    ref = _reference()
    rng = np.random.default_rng(3)
    history = [
        _obs(20.0 - k * 0.3 + rng.normal(0, 0.1), 8.0 + k, t=k, missing=k % 3) for k in range(8)
    ]
    full = sequence_inputs(ref, history)
    for k in range(TREND_EPOCHS, len(history)):
        window = history[k - TREND_EPOCHS : k + 1]
        np.testing.assert_array_equal(epoch_inputs(ref, window, TREND_EPOCHS), full[k])
    assert full[3, INPUT_NAMES.index("missing_fraction")] == 0.0
    assert full[4, INPUT_NAMES.index("missing_fraction")] == 1 / 40


@pytest.fixture(scope="module")
def ring_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("rings")
    conv = [0.0, 0.0, 0.1, 0.4, 0.9]
    base = site_survey(site_id="ring", convergence=conv, sigma=0.02, seed=1)
    paths = {"base": d / "base.nc"}
    write_survey(base, paths["base"])
    # Power-of-two scale: every length (positions, sigma, noise band draws) scales exactly.
    scaled = dataclasses.replace(
        base,
        site_id="ring-x4",
        positions=base.positions * 4.0,
        position_sigma=0.08,
        opening=dataclasses.replace(base.opening, width=base.opening.width * 4, height=82.4),
    )
    paths["scaled"] = d / "scaled.nc"
    write_survey(scaled, paths["scaled"])
    far = site_survey(site_id="ring", convergence=conv, sigma=0.02, seed=1, offset=(1e6, 1e6))
    far = dataclasses.replace(far, site_id="ring-far")
    paths["far"] = d / "far.nc"
    write_survey(far, paths["far"])
    return paths


@pytest.fixture(scope="module")
def ring_sequences(ring_files):
    seqs = load_sequences([str(p) for p in ring_files.values()], settings=FAST)
    return {s.site_id: s for s in seqs}


def test_load_sequences_follows_ingest(ring_sequences):
    seq = ring_sequences["ring"]
    assert seq.n_epochs == 5
    assert seq.reference_index == 0
    assert seq.region_positions.shape == (5, 42, 2)
    assert seq.reference.band is not None and seq.reference.band.samples == 16
    assert seq.truth["truth_crown_displacement"].tolist() == [0.0, 0.0, 0.1, 0.4, 0.9]
    assert seq.opening_height == pytest.approx(20.6)
    x = seq.inputs()
    drop = x[:, INPUT_NAMES.index("drop")]
    assert drop[0] == 0.0
    assert np.all(np.diff(drop[1:]) > 0)  # the rock converging shrinks the hole further


def test_inputs_do_not_depend_on_scale(ring_sequences):
    np.testing.assert_allclose(
        ring_sequences["ring-x4"].inputs(), ring_sequences["ring"].inputs(), rtol=1e-6, atol=1e-9
    )


def test_inputs_survive_a_huge_offset(ring_sequences):
    # ripser works in float32: at 1e6 m the barcode carries a few mm of rounding at most
    np.testing.assert_allclose(
        ring_sequences["ring-far"].inputs(), ring_sequences["ring"].inputs(), atol=0.05
    )


def test_broken_file_is_refused_by_name(tmp_path):
    from pathlib import Path

    broken = Path(__file__).parent / "data" / "broken" / "missing_x.nc"
    with pytest.raises(ValueError, match=r"missing_x\.nc: x"):
        load_sequences([str(broken)], settings=FAST, db=str(tmp_path / "s.sqlite"))
    with pytest.raises(ValueError, match="does not exist"):
        load_sequences([str(tmp_path / "nowhere.nc")], settings=FAST)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no survey file"):
        load_sequences([str(tmp_path / "empty")], settings=FAST)
