"""Training on labelled sequences and the plain-JSON model file."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from gprwarn.core import NoiseBand, Observation, Reference
from gprwarn.learn.dataset import SiteSequence
from gprwarn.learn.inputs import INPUT_NAMES
from gprwarn.learn.labels import State
from gprwarn.learn.model import (
    GAMMAS,
    LearnedModelError,
    load_learned_model,
    save_learned_model,
    train,
    training_set,
)


def make_sequence(kind: str, seed: int, epochs: int = 10) -> SiteSequence:
    """A site whose longest H1 bar shrinks with the (true) crown displacement, plus noise.

    ``kind``: "quiet" (nothing moves), "collapse" (crown accelerates from epoch 3).
    """
    rng = np.random.default_rng(seed)
    band = NoiseBand(0.02, 0.0, 0.004, -0.016, 0.016, 8.0, 0.7, 11.0, 16)
    ref = Reference(0, 20.0, 8.0, 0.02, 42, band, 7.5, 2.5)
    k = np.arange(epochs)
    crown = np.zeros(epochs) if kind == "quiet" else 0.05 * np.maximum(k - 2, 0) ** 2
    broken = np.zeros(epochs) if kind == "quiet" else np.minimum(k, 1) * 0.05 + 0.01 * k
    observations = []
    for e in range(epochs):
        length = 20.0 * (1 - 0.03 * crown[e]) * (1 + rng.normal(0, 0.004 if e else 0))
        count = 8.0 + (0 if kind == "quiet" else min(e, 4)) + (rng.integers(-1, 2) if e else 0)
        feats = {
            "h1_longest_length": length,
            "h1_count": float(count),
            "h1_length_sum": length + 2.0 * count,
            "h0_finite_length_mean": 5.0 + 0.05 * crown[e],
        }
        # The ring converges with the crown, in noise units (sigma 0.02 m over 42 blocks).
        moved = {
            "move_convergence_z": crown[e] / 0.4 * np.sqrt(42) / 0.02 / 10 + rng.normal(),
            "move_max_z": crown[e] / 0.02 + abs(rng.normal()) + 1.0,
            "move_max_z_limit": 5.17,
        }
        observations.append(Observation(e, feats, 0.02, 0, 42, movement=moved))
    return SiteSequence(
        site_id=f"{kind}-{seed}",
        source=f"{kind}-{seed}.nc",
        reference=ref,
        observations=observations,
        region_positions=np.zeros((epochs, 42, 2)),
        reference_index=0,
        sigma=np.full(epochs, 0.02),
        truth={"truth_crown_displacement": crown, "truth_broken_fraction": broken},
        opening_height=17.49,
    )


@pytest.fixture(scope="module")
def sequences():
    return [make_sequence("collapse", s) for s in range(4)] + [
        make_sequence("quiet", 100 + s) for s in range(4)
    ]


@pytest.fixture(scope="module")
def model(sequences):
    return train(sequences)


def test_training_set_labels_every_epoch(sequences):
    X, y, groups = training_set(sequences)
    assert X.shape == (80, len(INPUT_NAMES))
    assert set(np.unique(y)) == {0, 1, 2}
    assert (y[groups >= 4] == State.STABLE).all()  # quiet sites
    assert np.bincount(groups).tolist() == [10] * 8


def test_trained_at_the_grouped_point_with_the_loo_point_beside(model, sequences):
    from sklearn.model_selection import GroupKFold

    from gprwarn.lssvm import LSSVMClassifier, LSSVMClassifierCV

    est = model.estimator
    assert type(est).__name__ == "LSSVMClassifier"
    info = model.info
    assert info["selection"] == "grouped" and info["gamma"] == est.gamma in GAMMAS
    assert info["epochs_per_state"]["stable"] > 0
    X, y, groups = training_set(sequences)
    # The grouped point's error, by refitting every fold of whole sequences.
    wrong = 0
    for fit, held in GroupKFold(n_splits=8).split(X, y, groups):
        part = LSSVMClassifier(gamma=est.gamma, sigma=est.sigma).fit(X[fit], y[fit])
        wrong += int(np.sum(part.predict(X[held]) != y[held]))
    assert info["grouped_error"] == info["grouped_point"]["grouped_error"] == wrong / len(y)
    assert info["grouped_error"] <= info["loo_point"]["grouped_error"]
    # The leave-one-out point is the closed-form selector's, as before.
    loo = LSSVMClassifierCV(
        gammas=GAMMAS, sigmas=[f * np.sqrt(X.shape[1]) for f in (0.25, 0.5, 1.0, 2.0)]
    )
    loo.fit(X, y)
    assert info["loo_point"]["gamma"] == loo.gamma_ and info["loo_point"]["sigma"] == loo.sigma_
    assert info["loo_point"]["loo_error"] == loo.best_score_
    # the separable toy problem is learnt: a clearly collapsed epoch and a quiet one
    assert np.mean(model.predict(X) == y) >= 0.9


def test_the_loo_selection_is_kept_on_request(sequences):
    model = train(sequences, selection="loo")
    assert type(model.estimator).__name__ == "LSSVMClassifierCV"
    assert model.info["gamma"] == model.info["loo_point"]["gamma"]
    with pytest.raises(ValueError, match="selection"):
        train(sequences, selection="kfold")


def test_one_state_cannot_train():
    with pytest.raises(ValueError, match="at least 2 classes"):
        train([make_sequence("quiet", 1), make_sequence("quiet", 2)])


def test_round_trip_is_bit_identical_and_plain_json(model, sequences, tmp_path):
    path = tmp_path / "m.json"
    save_learned_model(model, path)
    document = json.loads(path.read_text())  # plain JSON, nothing to unpickle
    assert document["format"] == "gprwarn.learn" and document["format_version"] == 2
    assert document["input_names"] == list(INPUT_NAMES)
    assert document["gate"] == "h1_drop_band"
    packed = document["lssvm"]["fitted"]["X_fit_"]
    assert packed["dtype"] == "<f8" and packed["shape"] == list(model.estimator.X_fit_.shape)
    X, _, _ = training_set(sequences)
    full = load_learned_model(path, full=True)
    assert type(full.estimator).__name__ == "LSSVMClassifier"
    np.testing.assert_array_equal(full.estimator.X_fit_, model.estimator.X_fit_)
    np.testing.assert_array_equal(full.decision_function(X), model.decision_function(X))
    np.testing.assert_array_equal(full.predict(X), model.predict(X))
    assert full.name == "model" and full.info == model.info
    assert full.operating_point == model.operating_point and full.gate == model.gate


def test_numpy_predictor_matches_the_estimator(model, sequences, tmp_path):
    """What ingest uses (no scikit-learn import) against the LS-SVM's own decision values."""
    path = tmp_path / "m.json"
    save_learned_model(model, path)
    light = load_learned_model(path)
    assert type(light.estimator).__name__ == "RBFPredictor"
    np.testing.assert_array_equal(light.estimator.X_fit_, model.estimator.X_fit_)
    X, _, _ = training_set(sequences)
    rng = np.random.default_rng(0)
    X = np.vstack([X, X + rng.normal(0, 0.5, X.shape), 1e3 * rng.normal(size=(5, X.shape[1]))])
    np.testing.assert_allclose(
        light.decision_function(X), model.decision_function(X), rtol=1e-9, atol=1e-12
    )
    np.testing.assert_array_equal(light.predict(X), model.predict(X))


def test_loading_for_ingest_imports_no_training_code(model, tmp_path):
    """The load path of ingest: no scikit-learn, no training module, no LS-SVM package."""
    import subprocess
    import sys

    path = tmp_path / "m.json"
    save_learned_model(model, path)
    probe = (
        "import sys; from gprwarn.learn.rule import load_rule; load_rule(sys.argv[1]); "
        "bad = [m for m in ('sklearn', 'scipy', 'gprwarn.learn.model', 'gprwarn.lssvm'"
        ") if m in sys.modules]; print(bad)"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe, str(path)], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "[]", out.stdout


def _rewrite(path, edit, *, reseal=False):
    from gprwarn.learn.predict import checksum

    document = json.loads(path.read_text())
    edit(document)
    if reseal:
        document["checksum"] = checksum(document)
    path.write_text(json.dumps(document))


def test_refusals_name_the_field(model, tmp_path):
    path = tmp_path / "m.json"

    def fresh():
        save_learned_model(model, path)
        return path

    # any edit, anywhere, without a matching checksum
    _rewrite(fresh(), lambda d: d.update(name="other"))
    with pytest.raises(LearnedModelError, match="checksum: does not match"):
        load_learned_model(path)

    def flip_one_coefficient(d):
        import base64

        packed = d["lssvm"]["fitted"]["dual_coef_"]
        raw = bytearray(base64.b64decode(packed["base64"]))
        raw[3] ^= 0x01
        packed["base64"] = base64.b64encode(bytes(raw)).decode()

    _rewrite(fresh(), flip_one_coefficient)
    with pytest.raises(LearnedModelError, match="checksum: does not match"):
        load_learned_model(path)
    with pytest.raises(LearnedModelError, match="checksum: does not match"):
        load_learned_model(path, full=True)

    # consistent edits the loader must still refuse
    _rewrite(fresh(), lambda d: d.update(input_version=0), reseal=True)
    with pytest.raises(LearnedModelError, match=r"input_version.*retrain"):
        load_learned_model(path)

    def wrong_shape(d):
        d["lssvm"]["fitted"]["X_fit_"]["shape"][1] += 1

    _rewrite(fresh(), wrong_shape, reseal=True)
    with pytest.raises(LearnedModelError, match=r"lssvm\.fitted\.X_fit_: is malformed"):
        load_learned_model(path)

    def non_finite(d):
        import base64

        packed = d["lssvm"]["fitted"]["X_fit_"]
        raw = bytearray(base64.b64decode(packed["base64"]))
        raw[0:8] = np.array([np.nan]).tobytes()
        packed["base64"] = base64.b64encode(bytes(raw)).decode()

    _rewrite(fresh(), non_finite, reseal=True)
    with pytest.raises(LearnedModelError, match="must be finite"):
        load_learned_model(path)

    _rewrite(fresh(), lambda d: d.update(gate="open sesame"), reseal=True)
    with pytest.raises(LearnedModelError, match="gate: must be one of"):
        load_learned_model(path)

    _rewrite(fresh(), lambda d: d["operating_point"].update(critical="low"), reseal=True)
    with pytest.raises(LearnedModelError, match="operating_point: must give finite"):
        load_learned_model(path)

    _rewrite(fresh(), lambda d: d.update(format_version=1), reseal=True)
    with pytest.raises(LearnedModelError, match=r"format_version: is 1.*retrain"):
        load_learned_model(path)

    # a model file of the first format (LS-SVM JSON with a "learn" object)
    path.write_text(json.dumps({"format": "gprwarn.lssvm", "learn": {}}))
    with pytest.raises(LearnedModelError, match=r"first format.*retrain"):
        load_learned_model(path)

    fresh().write_text(path.read_text()[:-40])
    with pytest.raises(LearnedModelError, match="not valid JSON"):
        load_learned_model(path)

    with pytest.raises(LearnedModelError, match="cannot be read"):
        load_learned_model(tmp_path / "absent.json")


def test_failed_save_leaves_nothing(model, tmp_path, monkeypatch):
    import gprwarn.learn.model as m

    path = tmp_path / "m.json"
    save_learned_model(model, path)
    before = path.read_bytes()
    broken = m.LearnedModel(model.estimator, info={"bad": math.nan})
    with pytest.raises(ValueError):
        save_learned_model(broken, path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]


def _ring_file(path, kind, seed):
    import dataclasses

    from monitor_sites import site_survey

    from gprwarn.survey import write_survey

    conv = [0.0, 0.0, 0.0, 0.0] if kind == "quiet" else [0.0, 0.2, 0.5, 0.9, 1.4]
    survey = site_survey(site_id=f"{kind}{seed}", convergence=conv, sigma=0.02, seed=seed)
    broken = np.zeros(len(conv)) if kind == "quiet" else np.linspace(0.0, 0.2, len(conv))
    truth = {**survey.truth, "truth_broken_fraction": broken}
    write_survey(dataclasses.replace(survey, truth=truth), path)
    return path


def test_train_command(tmp_path):
    from click.testing import CliRunner

    from gprwarn.cli import main

    _ring_file(tmp_path / "a.nc", "collapse", 1)
    _ring_file(tmp_path / "b.nc", "quiet", 2)
    out = tmp_path / "model.json"
    result = CliRunner().invoke(main, ["train", str(tmp_path), "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "2 sequences, 9 epochs" in result.output
    assert load_learned_model(out).name == "model"
    # Version 2 reads the movement too: the collapse's last epoch (1.4 m) moved its far
    # field as well, so its registration is refused and the epoch is left out.
    result = CliRunner().invoke(
        main, ["train", str(tmp_path), "-o", str(out), "--input-version", "2"]
    )
    assert result.exit_code == 0, result.output
    assert "2 sequences, 8 epochs" in result.output
    assert load_learned_model(out).input_version == 2
    # The operating point's allowance: the library's by default, none on request.
    from gprwarn.cli.learn import train as train_command
    from gprwarn.learn.model import FALSE_ALARM_TARGET

    option = next(p for p in train_command.params if p.name == "false_alarm_target")
    assert option.default == FALSE_ALARM_TARGET
    assert load_learned_model(out).operating_point["false_alarm_target"] == FALSE_ALARM_TARGET
    result = CliRunner().invoke(
        main, ["train", str(tmp_path), "-o", str(out), "--false-alarm-target", "0"]
    )
    assert result.exit_code == 0, result.output
    assert load_learned_model(out).operating_point["false_alarm_target"] == 0.0

    # The same rock said untracked trains a model of untracked sites; a mix trains none.
    import netCDF4

    mixed = tmp_path / "mixed"
    mixed.mkdir()
    for name, kind, seed in (("c.nc", "collapse", 3), ("d.nc", "quiet", 4)):
        with netCDF4.Dataset(_ring_file(mixed / name, kind, seed), "a") as ds:
            ds.setncattr("block_tracking", "none")
    result = CliRunner().invoke(main, ["train", str(mixed), "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "2 sequences of sites without block identities" in result.output
    assert load_learned_model(out).block_tracking == "none"
    _ring_file(mixed / "e.nc", "quiet", 5)
    result = CliRunner().invoke(main, ["train", str(mixed), "-o", str(tmp_path / "no.json")])
    assert result.exit_code == 1
    assert "cannot train: the sequences mix tracked and untracked sites" in result.output
    assert not (tmp_path / "no.json").exists()

    bare = tmp_path / "bare"
    bare.mkdir()
    from monitor_sites import site_survey

    from gprwarn.survey import write_survey

    write_survey(site_survey(site_id="x", convergence=[0.0, 0.1]), bare / "x.nc")
    result = CliRunner().invoke(main, ["train", str(bare), "-o", str(tmp_path / "no.json")])
    assert result.exit_code == 1
    assert "truth_broken_fraction: missing" in result.output
    assert not (tmp_path / "no.json").exists()

    from pathlib import Path

    broken = Path(__file__).parent / "data" / "broken" / "missing_y.nc"
    result = CliRunner().invoke(main, ["train", str(broken), "-o", str(tmp_path / "no.json")])
    assert result.exit_code == 1
    assert "REJECTED" in result.output and "missing_y.nc: y" in result.output


def test_operating_point_keeps_out_of_site_false_alarms(model, sequences):
    """Brute force: refit without each fold of sites, score its stable epochs, count alarms."""
    from sklearn.model_selection import GroupKFold

    from gprwarn.learn.model import (
        DETECTION_TARGET,
        FALSE_ALARM_TARGET,
        OPERATING_FOLDS,
        alarm_scores,
    )
    from gprwarn.lssvm import LSSVMClassifier

    X, y, groups = training_set(sequences)
    warn = np.empty(len(y))
    crit = np.empty(len(y))
    for fit_idx, held in GroupKFold(n_splits=min(OPERATING_FOLDS, 8)).split(X, y, groups):
        part = LSSVMClassifier(gamma=model.info["gamma"], sigma=model.info["sigma"]).fit(
            X[fit_idx], y[fit_idx]
        )
        warn[held], crit[held] = alarm_scores(part.decision_function(X[held]), part.classes_)
    gates = np.concatenate([seq_gates(s) for s in sequences])
    first = np.r_[True, groups[1:] != groups[:-1]]  # each site's reference epoch, left out
    stable = (y == State.STABLE) & ~first
    point = model.operating_point
    assert point["stable_epochs"] == stable.sum()
    for key, score in (("warning", warn), ("critical", crit)):
        alarms = stable & gates & (score > point[key])
        assert alarms.sum() <= FALSE_ALARM_TARGET * stable.sum()
        if point[key] > 0.0:  # above the argmax classifier's 0: the smallest allowed threshold
            assert np.isclose(score[stable & gates], point[key], rtol=1e-9).any()
    assert point["warning"] >= 0.0
    # below 0 only to give CRITICAL to the detection target of the imminent epochs
    imminent = (y == State.COLLAPSE_IMMINENT) & ~first
    detected = (imminent & gates & (crit > point["critical"])).sum() / imminent.sum()
    if point["critical"] < 0.0:
        assert detected >= DETECTION_TARGET
        assert (imminent & gates & (crit > 0.0)).sum() / imminent.sum() < DETECTION_TARGET
    states, _, _ = model.assess(X)
    assert set(np.unique(states)) <= {0, 1, 2}


def test_critical_threshold_goes_below_0_only_as_far_as_the_detection_target():
    from gprwarn.learn.model import operating_point

    classes = [0, 1, 2]
    # 20 imminent epochs whose critical scores are -1.9, -1.8, ..., 0.0; 100 stable far below
    crit_imminent = np.linspace(-1.9, 0.0, 20)
    imminent = np.stack([np.full(20, -1.0), -1.0 - crit_imminent, np.full(20, -1.0)], axis=1)
    imminent[:, 2] = np.maximum(imminent[:, 0], imminent[:, 1]) + crit_imminent
    stable = np.tile([1.0, -1.0, -9.0], (100, 1))
    decisions = np.vstack([stable, imminent])
    y = np.r_[np.zeros(100, dtype=np.int64), np.full(20, 2)]
    # 0 detects none of them; 95 % of 20 = 19 must score above: just below the 19th highest
    point = operating_point(decisions, classes, y, target=0.01, detection=0.95)
    assert np.nextafter(crit_imminent[1], -np.inf) == pytest.approx(point["critical"], abs=0)
    # a closed gate is a miss: with the top two behind it, all 18 others are needed
    gates = np.r_[np.ones(100, bool), np.ones(18, bool), False, False]
    point = operating_point(decisions, classes, y, target=0.01, gates=gates, detection=0.95)
    assert point["critical"] < crit_imminent[0]
    # never below what the false-alarm target allows: stable epochs scoring -0.5
    decisions[:100] = [0.0, -1.0, -0.5]
    point = operating_point(decisions, classes, y, target=0.01, detection=0.95)
    assert point["critical"] == pytest.approx(-0.5)
    # detection=0: the plain rule, never below 0
    assert operating_point(decisions, classes, y, target=0.01, detection=0.0)["critical"] == 0.0


def seq_gates(seq):
    from gprwarn.learn.inputs import sequence_gates

    X = seq.inputs()
    return sequence_gates(seq.reference, seq.observations)[np.all(np.isfinite(X), axis=1)]


def test_operating_point_counts_gated_epochs_as_quiet():
    """Of n stable epochs floor(target n) may alarm: those behind a closed gate cannot."""
    from gprwarn.learn.model import operating_point

    classes = [0, 1, 2]
    # 200 stable epochs, scores rising; only the last 10 pass the gate
    warn_col = np.linspace(-3.0, 3.0, 200)
    decisions = np.stack([-warn_col, warn_col, np.full(200, -5.0)], axis=1)
    y = np.zeros(200, dtype=np.int64)
    gates = np.arange(200) >= 190
    point = operating_point(decisions, classes, y, target=0.01, gates=gates)
    assert point["stable_epochs"] == 200
    # 2 allowed: the third-highest gated score is the threshold
    warn = 2 * warn_col
    assert point["warning"] == pytest.approx(np.sort(warn[gates])[-3])
    # nothing through the gate: the argmax classifier's 0, never -inf
    point = operating_point(decisions, classes, y, target=0.01, gates=np.zeros(200, bool))
    assert point["warning"] == 0.0 and point["critical"] == 0.0
    # no gate: every epoch counts
    point = operating_point(decisions, classes, y, target=0.01)
    assert point["warning"] == pytest.approx(np.sort(warn)[-3])


def untracked(seq: SiteSequence) -> SiteSequence:
    """The same sequence as a site without block identities, its hole read by the bar's death."""
    import dataclasses

    birth = 2.0
    reference = dataclasses.replace(
        seq.reference,
        block_tracking="none",
        h1_longest_death=seq.reference.h1_longest_length + birth,
    )
    observations = [
        dataclasses.replace(o, features={**o.features, "h1_longest_birth": birth})
        for o in seq.observations
    ]
    return dataclasses.replace(
        seq, reference=reference, observations=observations, source="u-" + seq.source
    )


def test_a_model_knows_the_tracking_it_was_trained_on(model, sequences, tmp_path):
    assert model.block_tracking == "tracked"
    other = train([untracked(s) for s in sequences])
    assert other.block_tracking == "none"
    path = tmp_path / "u.json"
    save_learned_model(other, path)
    assert json.loads(path.read_text())["block_tracking"] == "none"
    assert load_learned_model(path).block_tracking == "none"
    assert load_learned_model(path, full=True).block_tracking == "none"
    # A file written before the field existed is a tracked model.
    save_learned_model(model, path)
    _rewrite(path, lambda d: d.pop("block_tracking"), reseal=True)
    assert load_learned_model(path).block_tracking == "tracked"
    _rewrite(path, lambda d: d.update(block_tracking="sometimes"), reseal=True)
    with pytest.raises(LearnedModelError, match=r"block_tracking: must be one of"):
        load_learned_model(path)


def test_tracked_and_untracked_sites_do_not_train_one_model(sequences):
    mixed = [*sequences[:-1], untracked(sequences[-1])]
    with pytest.raises(ValueError, match=r"mix tracked and untracked sites \(1 of 8.*u-quiet"):
        train(mixed)


def test_a_false_alarm_target_of_0_lets_no_training_stable_epoch_alarm(sequences):
    """Out-of-site scores recomputed by brute force: none of the stable epochs is above."""
    from sklearn.model_selection import GroupKFold

    from gprwarn.learn.model import OPERATING_FOLDS, alarm_scores
    from gprwarn.lssvm import LSSVMClassifier

    strict = train(sequences, false_alarm_target=0.0)
    assert strict.operating_point["false_alarm_target"] == 0.0
    X, y, groups = training_set(sequences)
    warn, crit = np.empty(len(y)), np.empty(len(y))
    for fit_idx, held in GroupKFold(n_splits=min(OPERATING_FOLDS, 8)).split(X, y, groups):
        part = LSSVMClassifier(gamma=strict.info["gamma"], sigma=strict.info["sigma"]).fit(
            X[fit_idx], y[fit_idx]
        )
        warn[held], crit[held] = alarm_scores(part.decision_function(X[held]), part.classes_)
    gates = np.concatenate([seq_gates(s) for s in sequences])
    first = np.r_[True, groups[1:] != groups[:-1]]
    stable = (y == State.STABLE) & ~first & gates
    point = strict.operating_point
    assert not (warn[stable] > point["warning"]).any()
    assert not (crit[stable] > point["critical"]).any()
