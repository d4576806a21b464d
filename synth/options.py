"""Options the synth commands share (``python -m synth blast`` and ``campaign``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import click

from synth.stages import DEFAULT_PHYSICS, PHYSICS

#: ``--physics``: which of :data:`synth.stages.PHYSICS` a simulation runs.
physics_option = click.option(
    "--physics",
    type=click.Choice(sorted(PHYSICS)),
    default=DEFAULT_PHYSICS,
    show_default=True,
    help="parallel-bond: bonds with a moment, rolling resistance, settle phases ending "
    "on their tolerance, the turned lattice, calibrated on the study's Table 5; rigid: "
    "the first model, kept for comparison (docs/SIMULATOR.md).",
)


def preset_option(default: str, help: str | None = None) -> Callable[[Any], Any]:
    """``--preset``: the scene preset (:data:`synth.scene.PRESETS`), as ``preset_name``."""
    from synth.scene import PRESETS

    return click.option(
        "--preset",
        "preset_name",
        type=click.Choice(sorted(PRESETS)),
        default=default,
        show_default=True,
        help=help,
    )
