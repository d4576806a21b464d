"""Scores, threshold calibration and baselines against hand-computed and brute-force values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_learn_model import make_sequence

from gprwarn.learn import evaluate as ev
from gprwarn.learn.model import train


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(0, 100, allow_nan=False), min_size=1, max_size=40),
    st.floats(0, 1),
)
def test_calibrated_threshold_is_the_smallest_that_keeps_the_rate(values, rate):
    t = ev.calibrate_threshold(values, rate)
    x = np.asarray(values)
    assert np.mean(x > t) <= rate + 1e-12
    # brute force: no candidate threshold below t keeps the rate
    for c in np.unique(x):
        if c < t:
            assert np.mean(x > c) > rate


def test_calibration_edge_cases():
    assert ev.calibrate_threshold([], 0.0) == math.inf
    assert ev.calibrate_threshold([1.0, 2.0, 3.0], 0.0) == 3.0
    assert ev.calibrate_threshold([1.0, 2.0, 3.0], 1.0) == -math.inf
    assert ev.calibrate_threshold([1.0, np.nan, 3.0], 0.5) == 1.0


def test_scores_by_hand():
    quiet = make_sequence("quiet", 1, epochs=5)
    falling = make_sequence("collapse", 2, epochs=5)
    states = [np.zeros(5, dtype=np.int64), np.array([0, 1, 1, 2, 2])]
    levels = [np.array([0, 0, 1, 0, 0]), np.array([0, 0, 1, 2, 1])]
    s = ev.score("m", levels, states, [quiet, falling], [None, 3])
    assert s.confusion.tolist() == [[5, 1, 0], [1, 1, 0], [0, 1, 1]]
    assert s.imminent_critical == 0.5 and s.imminent_alarm == 1.0
    assert s.damaged_critical == 0.0 and s.spared == "0 of 0"
    assert s.quiet_false_alarm == 0.25 and s.quiet_epochs == 4  # reference left out
    assert s.lead_alarm == [1] and s.lead_critical == [0]
    assert s.mean_lead() == 1.0 and s.missed("critical") == 0
    never = ev.score("m", [np.zeros(5, dtype=np.int64)], [states[1]], [falling], [3])
    assert never.lead_alarm == [None] and never.missed() == 1
    assert math.isnan(never.mean_lead())
    standing = np.array([0, 1, 1, 1, 1])  # damaged, never collapses
    over = ev.score("m", [np.array([0, 2, 1, 1, 0])], [standing], [falling], [None])
    assert over.damaged_critical == 0.25 and over.spared == "0 of 1"
    calm = ev.score("m", [np.array([0, 1, 1, 1, 0])], [standing], [falling], [None])
    assert calm.damaged_critical == 0.0 and calm.spared == "1 of 1"


def test_displacement_statistic_by_hand():
    seq = make_sequence("quiet", 3, epochs=3)
    pos = np.zeros((3, 42, 2))
    pos[1, 5] = [0.03, 0.04]  # 5 cm
    pos[2, 7] = [0.0, -0.2]
    pos[2, 8] = np.nan  # undetected blocks are left out
    seq = type(seq)(**{**seq.__dict__, "region_positions": pos})
    np.testing.assert_allclose(ev.displacement_statistic(seq), [0.0, 0.05 / 0.02, 0.2 / 0.02])


def test_h1_fixed_is_the_studys_criterion():
    seq = make_sequence("collapse", 4, epochs=8)
    drops = [
        (seq.reference.h1_longest_length - o.features["h1_longest_length"])
        / seq.reference.h1_longest_length
        for o in seq.observations
    ]
    expected = np.where(np.array(drops) > 0.006, 2, 0)
    expected[0] = 0
    np.testing.assert_array_equal(ev.h1_fixed_levels(seq), expected)


@pytest.fixture(scope="module")
def evaluation():
    train_seqs = [make_sequence("collapse", s) for s in range(4)]
    train_seqs += [make_sequence("quiet", 100 + s) for s in range(4)]
    model = train(train_seqs)
    held_out = [make_sequence("collapse", 50 + s) for s in range(3)]
    held_out += [make_sequence("quiet", 150 + s, epochs=20) for s in range(3)]
    return ev.evaluate_sequences(model, held_out)


def test_evaluation_tables(evaluation, tmp_path):
    assert len(evaluation.collapsing) == 3 and len(evaluation.quiet) == 3
    # the trained model is gated, so its ungated self is scored as a diagnostic
    assert set(evaluation.scores) == set(ev.METHODS) | {"rules_and_model", "model_ungated"}
    assert ev.methods(evaluation) == [*ev.METHODS, "rules_and_model", "model_ungated"]
    for both, r, mo in zip(
        evaluation.levels["rules_and_model"],
        evaluation.levels["rules"],
        evaluation.levels["model"],
        strict=True,
    ):
        np.testing.assert_array_equal(both, np.maximum(r, mo))
    m, d = evaluation.scores["model"], evaluation.scores["displacement"]
    # the gate only ever lowers a level: never an alarm the ungated classifier did not raise
    for gated, ungated in zip(
        evaluation.levels["model"], evaluation.levels["model_ungated"], strict=True
    ):
        assert np.all(gated <= ungated) and np.all((gated == ungated) | (gated == 0))
    # the displacement alarm is calibrated to no more false alarms than the model's
    assert d.quiet_false_alarm <= m.quiet_false_alarm + 1e-12
    assert d.quiet_epochs == m.quiet_epochs == 3 * 19
    dd = evaluation.scores["displacement_damaged"]
    assert dd.damaged_critical <= m.damaged_critical + 1e-12
    assert dd.thresholds["critical_sigmas"] >= dd.thresholds["warning_sigmas"]
    for s in evaluation.scores.values():
        assert s.confusion.sum() == 3 * 10 + 3 * 20
        assert len(s.lead_alarm) == 3
    text = ev.summary_table(evaluation)
    assert text.count("\n") == 1 + len(ev.methods(evaluation))
    assert "collapse imminent" in ev.confusion_table(m)
    assert ev.lead_table(evaluation).count("\n") == 1 + 3
    data = ev.to_dict(evaluation)
    assert data["methods"]["model"]["confusion"] == m.confusion.tolist()
    png = tmp_path / "lead.png"
    ev.plot_lead_times(evaluation, str(png))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_evaluate_command(tmp_path):
    import json

    from click.testing import CliRunner
    from test_learn_model import _ring_file

    from gprwarn.cli import main
    from gprwarn.learn.model import save_learned_model

    seqs = [make_sequence("collapse", s) for s in range(3)]
    seqs += [make_sequence("quiet", 10 + s) for s in range(3)]
    model = tmp_path / "m.json"
    save_learned_model(train(seqs), model)
    data = tmp_path / "data"
    data.mkdir()
    _ring_file(data / "a.nc", "collapse", 1)
    _ring_file(data / "b.nc", "quiet", 2)
    result = CliRunner().invoke(main, ["evaluate", str(data), "--model", str(model)])
    assert result.exit_code == 0, result.output
    assert "2 sequences: 1 collapsing, 1 quiet" in result.output
    summary = result.output.split("true state against level")[0]
    for name in (*ev.METHODS, *ev.DIAGNOSTICS):  # each row of the summary has its table
        assert f"| {name} |" in summary
        assert f"{name}: true state against level" in result.output
    result = CliRunner().invoke(main, ["evaluate", str(data), "--model", str(model), "--json"])
    doc = json.loads(result.output)
    assert doc["collapsing"] == 1 and set(doc["methods"]) >= set(ev.METHODS)
    assert sum(map(sum, doc["methods"]["model"]["confusion"])) == 5 + 4

    model.write_text("{}")
    result = CliRunner().invoke(main, ["evaluate", str(data), "--model", str(model)])
    assert result.exit_code == 1
    assert "INVALID" in result.output and "m.json" in result.output


def test_a_candidate_is_scored_beside_the_model_with_its_own_two_keys():
    train_seqs = [make_sequence("collapse", s) for s in range(4)]
    train_seqs += [make_sequence("quiet", 100 + s) for s in range(4)]
    model = train(train_seqs)
    held_out = [make_sequence("collapse", 60 + s) for s in range(2)]
    held_out += [make_sequence("quiet", 160 + s) for s in range(2)]
    # The model itself as its own candidate: the same levels, the same scores.
    result = ev.evaluate_sequences(model, held_out, candidates={"same": model})
    assert ev.methods(result)[-2:] == ["model_same", "two_key_same"]
    for mine, theirs in (("model", "model_same"), ("two_key", "two_key_same")):
        for a, b in zip(result.levels[mine], result.levels[theirs], strict=True):
            np.testing.assert_array_equal(a, b)
        assert result.scores[theirs].imminent_critical == result.scores[mine].imminent_critical


def test_forecast_scores_by_hand(monkeypatch):
    import gprwarn.site.forecast as site_forecast

    falling = make_sequence("collapse", 2, epochs=10)
    quiet = make_sequence("quiet", 5, epochs=10)
    levels = np.array([0, 0, 0, 1, 1, 1, 2, 2, 2, 2])  # amber from 3, red at 6
    made_at = []

    def fake(reference, history, rules, *, level_now, steps):
        t = len(history) - 1
        made_at.append(t)
        return {
            "methods": {
                "lssvm": {"critical_in": 6 - t if t > 3 else None},  # exact from epoch 4 on
                "inverse_velocity": {"critical_in": 1 if t < 5 else 9},  # 9: beyond the horizon
                "naive": {"critical_in": None},  # red taken as 6 epochs ahead: t + 6
            },
        }

    monkeypatch.setattr(site_forecast, "forecast_history", fake)
    scores = ev.forecast_scores(None, [falling, quiet], [levels, np.zeros(10, dtype=int)])
    assert made_at == [3, 4, 5]  # the collapsing sequence only, from amber to before red
    assert all(s.standing == 0 and s.false_red == 0 for s in scores.values())
    # the next-survey baseline: red at t + 1, against 6
    assert scores["next_survey"].errors == [2, 1, 0] and scores["next_survey"].safe == 1.0
    # red at 6; t = 3, 4, 5
    ls, iv, none = scores["lssvm"], scores["inverse_velocity"], scores["naive"]
    assert ls.errors == [3, 0, 0] and ls.answered == 2 and ls.safe == pytest.approx(2 / 3)
    assert ls.mae_answered == 0.0 and ls.warned == 1 and ls.sequences == 1
    assert iv.errors == [2, 1, 5] and iv.answered == 2 and iv.safe == pytest.approx(2 / 3)
    assert none.errors == [3, 4, 5] and none.safe == 0.0 and none.answered == 0
    assert none.warned == 0 and math.isnan(none.mae_answered)
    # the earlier of the two where both give a number: 1 (t=3), min(2, 1) (t=4), 1 (t=5)
    both = scores["combination"]
    assert both.errors == [2, 1, 0] and both.safe == 1.0 and both.mae == pytest.approx(1.0)
    assert "| combination | 3 (3) | 1.00 |" in ev.forecast_table(scores)

    # A standing site at WARNING on epochs 3, 4 and 7 (OK between): a forecast at each; a
    # number within the horizon is a red forecast for rock that stayed up.
    made_at.clear()
    standing = np.array([0, 0, 0, 1, 1, 0, 0, 1, 0, 0])
    scores = ev.forecast_scores(None, [falling, quiet], [levels, standing])
    assert made_at == [3, 4, 5, 3, 4, 7]
    assert {m: (s.standing, s.false_red) for m, s in scores.items()} == {
        "lssvm": (3, 1),  # None at t = 3, 2 at t = 4, -1 at t = 7 (beyond: not ahead)
        "inverse_velocity": (3, 2),  # 1 at t = 3, 4; 9 at t = 7: beyond the horizon
        "naive": (3, 0),
        "combination": (3, 2),
        "next_survey": (3, 3),
    }
    assert "| next_survey | 3 (3) | 1.00 | 1.00 | 100.0 % | 1 of 1 | 3 of 3 |" in (
        ev.forecast_table(scores)
    )


def test_a_forecast_of_too_few_epochs_counts_as_no_number(monkeypatch):
    import gprwarn.site.forecast as site_forecast

    falling = make_sequence("collapse", 2, epochs=10)
    levels = np.array([0, 0, 1, 1, 2, 2, 2, 2, 2, 2])  # amber from 2, red at 4
    monkeypatch.setattr(site_forecast, "forecast_history", lambda *a, **k: {"methods": {}})
    scores = ev.forecast_scores(None, [falling], [levels], steps=5)
    for m, s in scores.items():  # red taken as 6 ahead: 8 and 9 against 4
        if m == "next_survey":  # the baseline needs no history
            continue
        assert s.errors == [4, 5] and s.answered == 0 and s.safe == 0.0 and s.warned == 0


def test_evaluate_without_a_model_scores_untracked_files_with_the_untracked_model(tmp_path):
    import netCDF4
    from click.testing import CliRunner
    from test_learn_model import _ring_file

    from gprwarn.cli import main
    from gprwarn.learn.rule import default_model_path

    data = tmp_path / "data"
    data.mkdir()
    files = [_ring_file(data / "a.nc", "collapse", 1), _ring_file(data / "b.nc", "quiet", 2)]
    result = CliRunner().invoke(main, ["evaluate", str(data)])
    assert result.exit_code == 0, result.output
    assert f"model {default_model_path()}" in result.output
    for path in files:  # the same rock, said untracked (slot order is the file's own)
        with netCDF4.Dataset(path, "a") as ds:
            ds.setncattr("block_tracking", "none")
    result = CliRunner().invoke(main, ["evaluate", str(data)])
    assert result.exit_code == 0, result.output
    assert f"model {default_model_path('none')}" in result.output
