"""StaleRule and the stale-level setting: a stale alarm keeps its level (issue 13, item 6)."""

from __future__ import annotations

import pytest

from gprwarn.core import Level, StaleRule, WarningSettings, worst

DAY = 86400.0


@pytest.mark.parametrize("level", list(Level))
def test_kept_is_the_worse_of_the_last_level_and_unknown(level):
    finding = StaleRule(DAY).evaluate(3 * DAY, level)
    assert finding is not None and finding.rule == "stale"
    assert finding.level == worst([level, Level.UNKNOWN])
    assert "older than 1 d" in finding.reason and level.name in finding.reason


@pytest.mark.parametrize("level", list(Level))
def test_unknown_is_unknown_whatever_the_last_level(level):
    finding = StaleRule(DAY, "unknown").evaluate(3 * DAY, level)
    assert finding is not None and finding.level == Level.UNKNOWN


def test_a_young_epoch_is_not_stale_and_a_bad_choice_is_refused():
    assert StaleRule(DAY).evaluate(DAY, Level.CRITICAL) is None
    with pytest.raises(ValueError, match="stale_level"):
        StaleRule(DAY, "sometimes")


def test_settings_stored_before_the_stale_level_read_as_keep():
    from gprwarn.core import STALE_LEVELS

    old = WarningSettings().to_dict()
    del old["stale_level"]
    assert WarningSettings.from_dict(old).stale_level == "keep" == STALE_LEVELS[0]
    told = WarningSettings(stale_level="unknown")
    assert WarningSettings.from_dict(told.to_dict()) == told
    with pytest.raises(ValueError, match="stale_level"):
        WarningSettings.from_dict({**old, "stale_level": "loud"})
