"""The triangular blast pulse."""

import numpy as np
import pytest
from scipy.integrate import quad

from synth.blast import STUDY_PEAK_PRESSURE, Pulse


def test_shape_and_impulse():
    p = Pulse(peak=2.0e6)
    assert p(0.0) == 0.0 and p(-1.0) == 0.0 and p(0.035) == 0.0 and p(1.0) == 0.0
    assert p(0.005) == pytest.approx(2.0e6)
    assert p(0.0025) == pytest.approx(1.0e6)
    assert p(0.005 + 0.015) == pytest.approx(1.0e6)
    impulse, _ = quad(p, 0, 0.035, points=[0.005])
    assert impulse == pytest.approx(0.5 * 2.0e6 * 0.035)


def test_calibration_scales_the_peak():
    p = Pulse(calibration=0.01)
    assert p.peak == STUDY_PEAK_PRESSURE == 1.38e8
    assert p.applied_peak == pytest.approx(1.38e6)
    t = np.linspace(0, 0.04, 50)
    assert max(p(x) for x in t) <= p.applied_peak
