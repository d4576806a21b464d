"""The movement channel in ingest and the rules: registered, in its noise, never a false WARNING.

The statistics themselves are tested against their analytic cases in
tests/test_movement.py; here they go through a real ingest and the movement
rule, on the tests' site generator and on frame errors from synth.frame.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from monitor_sites import site_survey

from gprwarn.core import Level, MovementRule, Observation, WarningSettings, worst
from gprwarn.site.ingest import STORED, ingest_file
from gprwarn.store import open_store
from gprwarn.survey import write_survey
from synth.frame import with_frame_errors

FAST = WarningSettings(noise_samples=16)
QUIET = (0.0,) * 12


def _ingest(tmp_path, survey, **kwargs):
    path = write_survey(survey, tmp_path / f"{survey.site_id}.nc")
    store = open_store(tmp_path / "db.sqlite")
    result = ingest_file(store, path, settings=kwargs.pop("settings", FAST), **kwargs)
    assert result.status == STORED, result.message
    return store


def _findings(store, site_id, rule):
    return [[f for f in s.findings if f["rule"] == rule] for s in store.summaries(site_id)]


def test_frame_errors_on_a_quiet_site_raise_nothing_and_are_measured(tmp_path):
    quiet = site_survey(convergence=QUIET, sigma=0.02)
    erred, errors = with_frame_errors(quiet, seed=4)
    with _ingest(tmp_path, erred) as store:
        summaries = store.summaries("site-a")
        assert {Level(s.level) for s in summaries} == {Level.OK}
        assert not any(_findings(store, "site-a", "movement"))
        for s, error, k in zip(summaries, errors, range(len(errors)), strict=True):
            # the correction at the opening undoes this epoch's error relative to the
            # reference's (both erred), within the fit's noise (64 anchors, 2 cm)
            relative = errors[0].shift - error.shift
            shift = np.array([s.movement["reg_shift_x"], s.movement["reg_shift_y"]])
            assert np.linalg.norm(shift - relative) < 0.02, k
            # anchors ~30 m out: one standard error of the angle is about 0.007 deg
            turn = errors[0].angle_deg - error.angle_deg
            assert s.movement["reg_rotation_deg"] == pytest.approx(turn, abs=0.03)
    # Unregistered, the same epochs' largest block displacement is far beyond its noise:
    moved = np.nanmax(np.linalg.norm(erred.positions - erred.positions[0], axis=2), axis=1)
    assert moved[1:].min() / (np.sqrt(2) * 0.02) > 5.2


def test_a_convergence_inside_the_topologys_band_is_the_movement_keys_warning(tmp_path):
    # 5 cm of wall convergence on a 10 m opening: the hole shrinks by less than its
    # noise band, the ring's pooled movement is far beyond its own noise.
    survey = site_survey(convergence=(0.0, 0.0, 0.05, 0.05), sigma=0.02)
    with _ingest(tmp_path, survey) as store:
        summaries = store.summaries("site-a")
        levels = [Level(s.level) for s in summaries]
        assert levels[:2] == [Level.OK, Level.OK] and levels[2:] == [Level.WARNING] * 2
        # The generator moves a block at radius r by 0.05 * (10.3 / r)**2 towards the
        # opening: the region's mean of that is the convergence to find.
        site = store.get_site("site-a")
        where = np.isin(survey.block_ids, site.region_ids)
        r = np.linalg.norm(survey.positions[0][where], axis=1)
        expected = float(np.mean(0.05 * (10.3 / r) ** 2))
        for s in summaries[2:]:
            (finding,) = [f for f in s.findings if f["level"] == "WARNING"]
            assert (finding["rule"], finding["channel"]) == ("movement", "movement")
            assert "converged" in finding["reason"]
            # noise of the pooled mean: sqrt(2) * 2 cm / sqrt(42) = 4.4 mm
            assert s.movement["move_convergence"] == pytest.approx(expected, abs=0.013)
        assert not any(f["rule"] == "h1_drop" for s in summaries for f in s.findings)


def test_never_critical_from_movement_alone(tmp_path):
    # Half a metre of convergence, a hundred times its noise: still only amber from
    # movement; red is the topology's to give.
    survey = site_survey(convergence=(0.0, 0.5), sigma=0.02)
    with _ingest(tmp_path, survey) as store:
        last = store.summaries("site-a")[-1]
        (movement,) = [f for f in last.findings if f["rule"] == "movement"]
        assert movement["level"] == "WARNING" and movement["value"] > 10 * movement["threshold"]
        assert Level(last.level) == worst(Level[f["level"]] for f in last.findings)


def test_no_position_uncertainty_is_unknown_never_warning(tmp_path):
    survey = dataclasses.replace(site_survey(convergence=(0.0, 0.05, 0.05)), position_sigma=None)
    with _ingest(tmp_path, survey) as store:
        for s in store.summaries("site-a"):
            (finding,) = [f for f in s.findings if f["rule"] == "movement"]
            assert finding["level"] == "UNKNOWN" and "uncertainty" in finding["reason"]
            assert Level(s.level) == Level.UNKNOWN


def test_too_few_far_field_blocks_is_unknown_with_the_count(tmp_path):
    # Only the ring: nothing far from the opening to register on.
    survey = site_survey(convergence=(0.0, 0.05), extent=12.0)
    with _ingest(tmp_path, survey) as store:
        for s in store.summaries("site-a"):
            (finding,) = [f for f in s.findings if f["rule"] == "movement"]
            assert finding["level"] == "UNKNOWN" and "anchors" in finding["reason"]


def _observation(**movement):
    return Observation(0, {}, 0.02, 0, 42, movement=movement)


def test_the_rule_on_stored_values_nan_unusable_and_absent():
    rule = MovementRule()
    # Stored before the channel existed: nothing to say.
    assert rule.evaluate(None, [_observation()], 0) is None  # type: ignore[arg-type]
    nan = float("nan")
    unusable = {"move_unusable": 5.0, "move_blocks": 2.0, "move_max_z": nan}
    finding = rule.evaluate(None, [_observation(**unusable)], 0)  # type: ignore[arg-type]
    assert finding is not None and finding.level == Level.UNKNOWN
    assert "fewer than 3 region blocks" in finding.reason
    quiet = {
        "move_unusable": 0.0,
        "move_max": 0.05,
        "move_max_z": 1.8,
        "move_max_z_limit": 5.17,
        "move_convergence": 0.001,
        "move_convergence_z": 0.5,
    }
    assert rule.evaluate(None, [_observation(**quiet)], 0) is None  # type: ignore[arg-type]
    one_block = dict(quiet, move_max=0.4, move_max_z=14.0)
    finding = rule.evaluate(None, [_observation(**one_block)], 0)  # type: ignore[arg-type]
    assert finding is not None and finding.level == Level.WARNING
    assert "a region block moved 400 mm" in finding.reason and finding.threshold == 5.17
