"""Frame errors are rigid, bounded, per epoch, and leave what did not move alone."""

from __future__ import annotations

import math

import numpy as np
import pytest
from monitor_sites import site_survey

from synth.frame import FrameError, with_frame_errors


def _pairwise(points):
    ok = np.isfinite(points).all(axis=1)
    p = points[ok]
    return np.linalg.norm(p[:, None] - p[None], axis=-1)


def test_every_epoch_moves_rigidly_within_the_bounds():
    survey = site_survey(convergence=(0.0, 0.0, 0.0, 0.0), missing=0.1)
    erred, errors = with_frame_errors(survey, seed=3)
    assert len(errors) == survey.n_epochs
    for k in range(survey.n_epochs):
        # rigid: every distance within an epoch unchanged
        np.testing.assert_allclose(
            _pairwise(erred.positions[k]), _pairwise(survey.positions[k]), atol=1e-9
        )
        np.testing.assert_array_equal(np.isnan(erred.positions[k]), np.isnan(survey.positions[k]))
        assert abs(errors[k].angle_deg) <= 0.5
        assert np.linalg.norm(errors[k].shift) <= 0.5
    moved = [np.nanmax(np.abs(erred.positions[k] - survey.positions[k])) for k in range(3)]
    assert min(moved) > 1e-3  # the errors are there
    assert erred.truth.keys() == survey.truth.keys()
    np.testing.assert_array_equal(erred.times, survey.times)


def test_the_pivot_does_not_turn_and_a_point_off_it_does_by_the_angle():
    error = FrameError(0.5, np.zeros(2), np.array([10.0, 20.0]))
    points = np.array([[10.0, 20.0], [20.0, 20.0]])
    out = error.apply(points)
    np.testing.assert_allclose(out[0], points[0])
    angle = math.degrees(math.atan2(out[1, 1] - 20.0, out[1, 0] - 10.0))
    assert angle == pytest.approx(0.5)


def test_the_same_seed_gives_the_same_errors_and_another_seed_others():
    survey = site_survey(convergence=(0.0, 0.0, 0.0, 0.0), missing=0.1)
    a, _ = with_frame_errors(survey, seed=1)
    b, _ = with_frame_errors(survey, seed=1)
    c, _ = with_frame_errors(survey, seed=2)
    np.testing.assert_array_equal(a.positions, b.positions)
    assert not np.allclose(a.positions, c.positions, equal_nan=True)
