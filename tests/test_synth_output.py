"""Survey output: noise, undetected blocks, truth, a valid file through the survey writer."""

import numpy as np
import pytest

from gprwarn.survey import read_survey
from synth.output import EPOCH_SPACING, START_TIME, epochs_to_survey, measured_positions, write
from synth.scene import Scene
from synth.stages import Epoch


def fake_epochs(n_epochs=4, n_blocks=50):
    rng = np.random.default_rng(0)
    base = rng.uniform(0, 100, (n_blocks, 2))
    return [
        Epoch(k, base + 0.01 * k, 0.1 * k, 0.2 * k, 0.01 * k, float(k), 10 * k)
        for k in range(n_epochs)
    ]


def test_noise_has_the_requested_sigma():
    truth = np.zeros((20, 500, 2))
    out = measured_positions(truth, np.random.default_rng(1), 0.02)
    assert out.std() == pytest.approx(0.02, rel=0.03)
    assert abs(out.mean()) < 0.001
    assert np.array_equal(measured_positions(truth, np.random.default_rng(1), 0.0), truth)


def test_missing_fraction_per_epoch_never_all_missing():
    truth = np.ones((5, 40, 2))
    out = measured_positions(truth, np.random.default_rng(2), 0.0, missing_fraction=0.25)
    missing = np.isnan(out[..., 0])
    assert (missing.sum(axis=1) == 10).all()
    assert np.array_equal(np.isnan(out[..., 0]), np.isnan(out[..., 1]))
    almost = measured_positions(truth[:, :3], np.random.default_rng(2), 0.0, 0.99)
    assert (~np.isnan(almost[..., 0])).sum(axis=1).min() >= 1
    with pytest.raises(ValueError, match="missing fraction"):
        measured_positions(truth, np.random.default_rng(2), 0.0, missing_fraction=1.0)
    with pytest.raises(ValueError, match="noise"):
        measured_positions(truth, np.random.default_rng(2), -1.0)


def test_survey_round_trip_is_valid(tmp_path):
    epochs = fake_epochs()
    ids = np.arange(100, 150)
    survey = epochs_to_survey(Scene(), epochs, ids, site_id="t", noise=0.02, seed=3)
    path = write(survey, tmp_path / "s.nc")
    back = read_survey(path)
    assert back.site_id == "t" and back.n_epochs == 4 and np.array_equal(back.block_ids, ids)
    assert np.array_equal(back.times, START_TIME + EPOCH_SPACING * np.arange(4))
    assert np.array_equal(back.events, [0, 1, 2, 3])
    assert back.position_sigma == 0.02
    assert back.opening.width == 20.59 and back.opening.center_x == 70.0
    assert np.allclose(back.truth["truth_crown_displacement"], [0, 0.1, 0.2, 0.3])
    assert set(back.truth) == {
        "truth_crown_displacement",
        "truth_max_displacement",
        "truth_broken_fraction",
    }
    err = back.positions - np.stack([e.centroids for e in epochs])
    assert err.std() == pytest.approx(0.02, rel=0.2)
