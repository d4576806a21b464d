"""Options the synth commands share (``python -m synth blast`` and ``campaign``)."""

from __future__ import annotations

import click

from synth.stages import PHYSICS

#: ``--physics``: which of :data:`synth.stages.PHYSICS` a simulation runs.
physics_option = click.option(
    "--physics",
    type=click.Choice(sorted(PHYSICS)),
    default="rigid",
    show_default=True,
    help="rigid: the shipped model; parallel-bond: bonds with a moment, rolling "
    "resistance, settle phases ending on their tolerance (docs/SIMULATOR.md).",
)
