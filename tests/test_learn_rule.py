"""The learned rule in the rule engine: levels, findings, the factory, ingest end to end."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from monitor_sites import site_survey

from gprwarn.core import (
    Level,
    NoiseBand,
    Observation,
    Reference,
    WarningSettings,
    build_rules,
    evaluate,
)
from gprwarn.learn import rule as learned
from gprwarn.learn.model import LearnedModel, LearnedModelError, save_learned_model
from gprwarn.lssvm import LSSVMClassifier
from gprwarn.site.assess import site_rules


@pytest.fixture(scope="module")
def model():
    """A classifier of the relative drop: < 2 % stable, 2-10 % damaged, > 10 % imminent.

    Trained on the inputs of single epochs of known drop, so its behaviour is known.
    """
    from gprwarn.learn.inputs import INPUT_SETS, epoch_inputs

    drops = np.concatenate([np.linspace(-0.015, 0.015, 20), np.linspace(0.03, 0.09, 20)])
    drops = np.concatenate([drops, np.linspace(0.12, 0.5, 20)])
    # Version 1 (the topology alone): what a model trained before the movement inputs reads.
    X = np.stack([epoch_inputs(reference(), [obs(20.0 * (1 - d))], 0, 1) for d in drops])
    y = np.repeat([0, 1, 2], 20)
    estimator = LSSVMClassifier(gamma=100.0, sigma=1.0).fit(X, y)
    return LearnedModel(estimator, name="model", input_names=INPUT_SETS[1], input_version=1)


def reference():
    band = NoiseBand(0.02, 0.0, 0.004, -0.016, 0.016, 8.0, 0.7, 11.0, 16)
    return Reference(0, 20.0, 8.0, 0.02, 42, band, 7.5, 2.5)


def obs(length, t=0):
    feats = {
        "h1_longest_length": length,
        "h1_count": 8.0,
        "h1_length_sum": length,
        "h0_finite_length_mean": 5.0,
    }
    moved = {"move_convergence_z": 0.0, "move_max_z": 1.0, "move_max_z_limit": 5.17}
    return Observation(t, feats, 0.02, 0, 42, movement=moved)


@pytest.mark.parametrize(
    ("length", "level", "state"),
    [(20.0, None, None), (18.8, Level.WARNING, "damaged"), (14.0, Level.CRITICAL, "collapse")],
)
def test_levels_follow_the_predicted_state(model, length, level, state):
    rule = learned.LearnedRule(model, source="m.json")
    finding = rule.evaluate(reference(), [obs(length)], 0)
    if level is None:
        assert finding is None
        return
    assert finding.rule == "model"
    assert finding.level == level
    assert state in finding.reason and "m.json" in finding.reason
    assert math.isfinite(finding.value)


class _AlwaysImminent:
    """An estimator that calls every epoch collapse imminent, to see what the gate does."""

    classes_ = np.array([0, 1, 2])

    def decision_function(self, X):
        return np.tile([-1.0, -1.0, 1.0], (len(np.atleast_2d(X)), 1))


@pytest.mark.parametrize(
    ("length", "gated"),
    [(20.0, True), (20.0 * (1 - 0.015), True), (20.0 * (1 + 0.015), True), (19.6, False)],
)
def test_the_gate_silences_epochs_inside_the_noise_band(length, gated):
    """Band: drop within +-1.6 % at sigma 0.02. Inside it the model cannot raise a level."""
    reference_, history = reference(), [obs(length)]
    rule = learned.LearnedRule(LearnedModel(_AlwaysImminent(), gate="h1_drop_band"))
    finding = rule.evaluate(reference_, history, 0)
    assert (finding is None) == gated
    if not gated:
        assert finding.level == Level.CRITICAL
    ungated = learned.LearnedRule(LearnedModel(_AlwaysImminent(), gate="none"))
    assert ungated.evaluate(reference_, history, 0).level == Level.CRITICAL


def test_the_gate_is_closed_without_a_noise_band():
    """No position uncertainty, no band: the model's inputs mean nothing, it says nothing."""
    reference_ = dataclasses.replace(reference(), band=None)
    rule = learned.LearnedRule(LearnedModel(_AlwaysImminent(), gate="h1_drop_band"))
    assert rule.evaluate(reference_, [obs(19.6)], 0) is None


def test_no_barcode_means_nothing_to_say(model):
    rule = learned.LearnedRule(model)
    assert rule.evaluate(reference(), [Observation(0, {}, 0.02, 42, 42)], 0) is None
    assert rule.lookback == model.trend_epochs
    assert rule.channel == "topology"  # a version-1 model reads the barcode alone


def test_a_version_2_model_says_nothing_where_the_movement_was_not_measured():
    from gprwarn.learn.inputs import INPUT_SETS

    version_2 = LearnedModel(
        _AlwaysImminent(), gate="none", input_names=INPUT_SETS[2], input_version=2
    )
    rule = learned.LearnedRule(version_2)
    assert rule.channel == "topology+movement"
    assert rule.evaluate(reference(), [obs(14.0)], 0).level == Level.CRITICAL
    unregistered = dataclasses.replace(obs(14.0), movement={"move_unusable": 4.0})
    assert rule.evaluate(reference(), [unregistered], 0) is None


def test_factory_reads_extra_model_and_default(model, tmp_path, monkeypatch):
    path = tmp_path / "mine.json"
    save_learned_model(model, path)
    r = learned.learned_rule_factory(WarningSettings(extra={"model": str(path)}))
    assert isinstance(r, learned.LearnedRule) and r.source == "mine.json"
    assert learned.learned_rule_factory(WarningSettings(extra={"model": "none"})) is None
    with pytest.raises(LearnedModelError, match=r"absent\.json: \(file\): cannot be read"):
        absent = str(tmp_path / "absent.json")
        learned.learned_rule_factory(WarningSettings(extra={"model": absent}))
    # No setting in the Python API: the core rules alone (`gprwarn ingest` stores "default").
    monkeypatch.setattr(learned, "default_model_path", lambda: path)
    assert learned.learned_rule_factory(WarningSettings()) is None
    default = learned.learned_rule_factory(WarningSettings(extra={"model": "default"}))
    assert default.source == "mine.json"


def test_shipped_default_model_loads():
    assert learned.default_model_path().is_file()  # package data: it ships with gprwarn
    r = learned.learned_rule_factory(WarningSettings(extra={"model": "default"}))
    assert r is not None and r.name == "model"


def test_no_model_setting_builds_no_model_rule():
    assert "model" not in [r.name for r in site_rules(WarningSettings())]
    assert "model" not in [
        r.name for r in build_rules(WarningSettings(extra={"model": "default"}))
    ]


def test_joins_the_engine_and_names_itself(model, tmp_path):
    path = tmp_path / "m.json"
    save_learned_model(model, path)
    rules = site_rules(WarningSettings(extra={"model": str(path)}))
    verdict = evaluate(rules, reference(), [obs(20.0), obs(14.0, 1)], 1)
    assert verdict.level == Level.CRITICAL
    assert "model" in [f.rule for f in verdict.findings]
    assert "model: learned model predicts 'collapse imminent'" in verdict.reason


def test_ingest_stores_the_models_findings(model, tmp_path):
    """The wiring: a model named in the site's settings joins its rules."""
    from gprwarn.site.ingest import ingest_file
    from gprwarn.store import open_store
    from gprwarn.survey import write_survey

    path = tmp_path / "m.json"
    save_learned_model(model, path)
    survey = site_survey(site_id="s", convergence=[0.0, 0.0, 1.5], sigma=0.02, seed=2)
    write_survey(survey, tmp_path / "s.nc")
    settings = WarningSettings(noise_samples=8, extra={"model": str(path)})
    with open_store(tmp_path / "db.sqlite") as store:
        result = ingest_file(store, tmp_path / "s.nc", settings=settings)
        assert result.status == "stored", result.message
        last = store.summaries("s")[-1]
    rules = [f["rule"] for f in last.findings]
    assert "model" in rules
    assert last.level == Level.CRITICAL


def test_the_shipped_untracked_model_loads_and_was_trained_on_untracked_sites():
    from gprwarn.learn.predict import read_model

    assert learned.default_model_path("none").is_file()  # package data, as the tracked one
    assert read_model(learned.default_model_path("none")).block_tracking == "none"
    assert read_model(learned.default_model_path()).block_tracking == "tracked"
    r = learned.learned_rule_factory(WarningSettings(extra={"model": "default-untracked"}))
    assert r is not None and r.model.block_tracking == "none"


def test_a_new_site_keeps_only_a_model_of_its_own_kind(model, tmp_path):
    import dataclasses

    tracked_file, untracked_file = tmp_path / "t.json", tmp_path / "u.json"
    save_learned_model(model, tracked_file)
    save_learned_model(dataclasses.replace(model, block_tracking="none"), untracked_file)
    for tracking, default, own, other in (
        ("tracked", "default", tracked_file, untracked_file),
        ("none", "default-untracked", untracked_file, tracked_file),
    ):
        assert learned.model_for("default", tracking) == default
        assert learned.model_for("default-untracked", tracking) == default
        assert learned.model_for(str(own), tracking) == str(own)
        assert learned.model_for(str(other), tracking) == "none"  # the rules alone
        assert learned.model_for("none", tracking) == "none"
        assert learned.model_for(None, tracking) is None
    with pytest.raises(LearnedModelError, match=r"absent\.json: \(file\): cannot be read"):
        learned.model_for(str(tmp_path / "absent.json"), "none")
