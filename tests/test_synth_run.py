"""Whole sequences: determinism, the study's trend, pressure ordering (slow ones marked)."""

import numpy as np
import pytest
from synth_scenes import SMALL

from gprwarn.survey import read_survey, write_survey
from synth.blast import Pulse
from synth.run import simulate, study_trend
from synth.scene import preset
from synth.stages import RunConfig

# METHOD.md section 4, the study's Table 5 (crown, upper collapse zone), blasts 0-20.
STUDY_CROWN = [
    0.208,
    0.212,
    0.249,
    0.253,
    0.272,
    0.488,
    0.580,
    0.674,
    0.804,
    0.908,
    1.12,
    1.292,
    1.389,
    1.67,
    1.843,
    2.08,
    2.121,
    2.457,
    2.65,
    2.97,
    3.331,
]


def test_trend_criterion_accepts_the_study_and_rejects_other_shapes():
    assert all(study_trend(STUDY_CROWN).values())
    ramp = np.linspace(0.2, 3.3, 21)
    assert not study_trend(ramp)["creep"]
    early_jump = [0.2, 2.0, *np.linspace(2.0, 3.3, 19)]
    assert not all(study_trend(early_jump).values())
    reverse = np.array(STUDY_CROWN)
    reverse[12] = 0.5
    assert not study_trend(reverse)["monotonic"]
    stalls = STUDY_CROWN[:6] + [0.49] * 15
    assert not study_trend(stalls)["growth"]
    with pytest.raises(ValueError):
        study_trend([0, 1, 2])


def test_same_seed_same_file_other_seed_other_rock(tmp_path):
    def run(seed, name):
        s = simulate(SMALL, RunConfig(blasts=1, seed=seed, settle_cap=0.3), site_id="d")
        return write_survey(s, tmp_path / name)

    a, b, c = run(7, "a.nc"), run(7, "b.nc"), run(8, "c.nc")
    assert a.read_bytes() == b.read_bytes()
    sa, sc = read_survey(a), read_survey(c)
    assert not np.array_equal(sa.positions, sc.positions)
    # The seed changes the rock (bond strengths), not only the noise.
    assert not np.array_equal(sa.truth["truth_broken_fraction"], sc.truth["truth_broken_fraction"])
    # The file says how it was made, the stress ratio included.
    assert sa.attrs["synth_seed"] == 7 and sa.attrs["synth_k0"] == SMALL.lateral_stress_ratio


def test_quiet_site_needs_zero_blasts():
    with pytest.raises(ValueError, match="quiet site"):
        simulate(SMALL, RunConfig(blasts=2), epochs=3)


@pytest.mark.slow
def test_default_sequence_follows_the_studys_table_5():
    # Issue #16's targets for the default preset and physics: the crown within a factor
    # of 2 of the study's after every blast 5-20, the opening open at blast 20 (crown
    # under 30 % of its height), the study's trend, every settle phase on its tolerance.
    from synth.stages import DEFAULT_PHYSICS, with_physics

    scene, config = with_physics(DEFAULT_PHYSICS, preset("default"), RunConfig(blasts=20))
    settled = []
    s = simulate(scene, config, noise=0.0, on_epoch=lambda e: settled.append(e.settled))
    crown = np.asarray(s.truth["truth_crown_displacement"])
    ratio = crown[5:] / np.asarray(STUDY_CROWN)[5:]
    assert np.all((ratio >= 0.5) & (ratio <= 2.0)), np.round(ratio, 2)
    assert crown[-1] < 0.3 * scene.opening_height
    checks = study_trend(crown)
    assert all(checks.values()), checks
    assert all(settled)


@pytest.mark.slow
def test_default_larger_peak_pressure_never_does_less_damage():
    finals = []
    for cal in (0.006, 0.009, 0.012):
        s = simulate(preset("default"), RunConfig(blasts=6, pulse=Pulse(calibration=cal)))
        finals.append(
            (s.truth["truth_broken_fraction"][-1], s.truth["truth_crown_displacement"][-1])
        )
    broken = [f[0] for f in finals]
    crown = [f[1] for f in finals]
    assert broken == sorted(broken)
    assert crown == sorted(crown)
