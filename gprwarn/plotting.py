"""matplotlib for gprwarn's pictures: the Agg backend, and the same look in every process.

The report and the evaluation's charts are written from cron and from
scripts: no display, and no dependence on the process's matplotlib settings.
A user's matplotlibrc, or a library imported beside gprwarn (persim 0.3's
landscapes module switches ``text.usetex`` on at import), would otherwise
style the charts, and with ``text.usetex`` every tick label needs a LaTeX
install.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar

_Draw = TypeVar("_Draw", bound=Callable[..., Any])


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (no display needed, safe under cron)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def own_style(draw: _Draw) -> _Draw:
    """Decorate a drawing function to draw with matplotlib's own defaults.

    The caller's settings are left as they were once it returns.
    """

    @functools.wraps(draw)
    def drawn(*args: Any, **kwargs: Any) -> Any:
        with pyplot().style.context("default"):
            return draw(*args, **kwargs)

    return drawn  # type: ignore[return-value]
