"""The damage states and the collapse epoch, against hand-computed cases and invariances."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gprwarn.learn.labels import (
    COLLAPSE_CROWN,
    DAMAGE_BROKEN,
    DAMAGE_CROWN,
    IMMINENT_GROWTH,
    LabelError,
    State,
    collapse_epoch,
    collapse_from_truth,
    damage_states,
    states_from_truth,
)

H = 10.0  # opening height: thresholds 0.3 m collapse, 0.02 m damage, 0.05 m growth


def test_thresholds_as_documented():
    assert COLLAPSE_CROWN * H == pytest.approx(0.3)
    assert DAMAGE_CROWN * H == pytest.approx(0.02)
    assert IMMINENT_GROWTH * H == pytest.approx(0.05)
    assert DAMAGE_BROKEN == pytest.approx(0.02)


def test_hand_computed_sequence():
    # dc = 0, .01, .04, .07, .35, .36 ; db = 0, .01, .01, .01, .05, .06 ; growth = 0, .01, .03,
    # .03, .28, .01
    crown = [0.20, 0.21, 0.24, 0.27, 0.55, 0.56]
    broken = [0.04, 0.05, 0.05, 0.05, 0.09, 0.10]
    states = damage_states(crown, broken, opening_height=H)
    assert states.tolist() == [0, 0, 1, 1, 2, 2]
    assert collapse_epoch(crown, opening_height=H) == 4


def test_fast_growth_is_imminent_before_collapse():
    # growth .06 m in one epoch with dc = .08 < collapse: imminent, not yet collapsed
    crown = [0.0, 0.02, 0.08, 0.09]
    broken = [0.0, 0.0, 0.0, 0.0]
    assert damage_states(crown, broken, opening_height=H).tolist() == [0, 1, 2, 1]
    assert collapse_epoch(crown, opening_height=H) is None


def test_broken_bonds_alone_damage():
    crown = [0.0, 0.0, 0.0]
    broken = [0.30, 0.31, 0.33]  # db = 0, .01, .03
    assert damage_states(crown, broken, opening_height=H).tolist() == [0, 0, 1]


def test_reference_other_than_first():
    crown = [5.0, 0.0, 0.01, 0.5]
    broken = [0.0, 0.0, 0.0, 0.0]
    states = damage_states(crown, broken, opening_height=H, reference=1)
    assert states[1:].tolist() == [0, 0, 2]
    assert collapse_epoch(crown, opening_height=H, reference=1) == 3


def test_quiet_site_is_stable():
    crown = np.full(30, 0.21)
    broken = np.full(30, 0.04)
    assert (damage_states(crown, broken) == State.STABLE).all()
    assert collapse_epoch(crown) is None


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.integers(0, 16), min_size=2, max_size=12),
    st.integers(-1000, 1000),
    st.integers(-3, 3),
)
def test_invariant_to_offset_and_scale(eighths, offset, power):
    """Only displacement since the reference counts, and scaling crown and opening alike
    changes nothing (eighths of a metre, integer offsets and powers of two keep the
    arithmetic exact, so no value can round across a threshold)."""
    crown = np.cumsum(np.asarray(eighths) / 8.0)
    broken = np.linspace(0, 0.1, len(crown))
    base = damage_states(crown, broken, opening_height=H)
    shifted = damage_states(crown + offset, broken, opening_height=H)
    scale = 2.0**power
    scaled = damage_states(crown * scale, broken, opening_height=H * scale)
    assert base.tolist() == shifted.tolist() == scaled.tolist()
    assert collapse_epoch(crown * scale, opening_height=H * scale) == collapse_epoch(
        crown + offset, opening_height=H
    )


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0, 1), min_size=1, max_size=12))
def test_collapse_epoch_is_first_collapsed_state(increments):
    crown = np.concatenate([[0.0], np.cumsum(increments)])
    states = damage_states(crown, np.zeros_like(crown), opening_height=H)
    c = collapse_epoch(crown, opening_height=H)
    collapsed = np.nonzero(crown - crown[0] >= COLLAPSE_CROWN * H)[0]
    assert c == (int(collapsed[0]) if collapsed.size else None)
    if c is not None:
        assert states[c] == State.COLLAPSE_IMMINENT


def test_truth_state_taken_as_given():
    truth = {"truth_state": np.array([0, 1, 2, 2])}
    assert states_from_truth(truth).tolist() == [0, 1, 2, 2]
    assert collapse_from_truth(truth) == 2


def test_truth_state_out_of_range_is_named():
    with pytest.raises(LabelError, match=r"f\.nc: truth_state: must be 0 \(stable\)"):
        states_from_truth({"truth_state": np.array([0, 3])}, source="f.nc")


def test_missing_truth_is_named():
    with pytest.raises(LabelError, match=r"f\.nc: truth_crown_displacement: missing"):
        states_from_truth({}, source="f.nc")
    with pytest.raises(LabelError, match="truth_broken_fraction: must have one value per epoch"):
        states_from_truth(
            {"truth_crown_displacement": np.zeros(3), "truth_broken_fraction": np.zeros(2)}
        )
    with pytest.raises(LabelError, match="must be finite"):
        states_from_truth(
            {
                "truth_crown_displacement": np.array([0.0, np.nan]),
                "truth_broken_fraction": np.zeros(2),
            }
        )


def test_from_truth_matches_definition():
    crown = np.array([0.2, 0.21, 0.24, 0.27, 0.55, 0.56])
    broken = np.array([0.04, 0.05, 0.05, 0.05, 0.09, 0.10])
    truth = {"truth_crown_displacement": crown, "truth_broken_fraction": broken}
    assert states_from_truth(truth, opening_height=H).tolist() == [0, 0, 1, 1, 2, 2]
    assert collapse_from_truth(truth, opening_height=H) == 4


def test_bad_arguments():
    with pytest.raises(ValueError, match="one length"):
        damage_states([0, 1], [0])
    with pytest.raises(ValueError, match="opening_height"):
        damage_states([0, 1], [0, 0], opening_height=0)
