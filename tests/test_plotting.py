"""gprwarn.plotting: drawing with matplotlib's own defaults, the caller's settings kept."""

from __future__ import annotations

import matplotlib

from gprwarn.plotting import own_style, pyplot


def test_a_decorated_drawing_sees_the_defaults_and_leaves_the_callers_settings():
    @own_style
    def seen() -> tuple[bool, float]:
        rc = matplotlib.rcParams
        return rc["text.usetex"], rc["lines.linewidth"]

    default = matplotlib.rcParamsDefault["lines.linewidth"]
    with matplotlib.rc_context({"text.usetex": True, "lines.linewidth": 9.0}):
        assert seen() == (False, default)
        assert matplotlib.rcParams["text.usetex"] and matplotlib.rcParams["lines.linewidth"] == 9.0
    assert seen.__name__ == "seen"


def test_pyplot_is_on_agg():
    assert pyplot().get_backend().lower() == "agg"
