"""``python -m synth``: generate survey files from the simulator."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import click

from gprwarn import __version__
from synth.blast import STUDY_PEAK_PRESSURE, Pulse
from synth.campaign import campaign
from synth.integrator import SimulationError
from synth.options import physics_option, preset_option
from synth.scene import LATTICES, Scene, preset
from synth.stages import DEFAULT_PHYSICS, PHYSICS, Epoch, RunConfig, with_physics


@click.group()
# synth ships in gprwarn's distribution: one version for both.
@click.version_option(__version__, prog_name="synth")
def main() -> None:
    """The synth discrete element simulator of a blast-loaded tunnel."""


def _physics_own(name: str) -> str:
    """Help text: each physics' own value of a scene or run setting (``PHYSICS``)."""
    scene, run = Scene(), RunConfig()
    values = []
    for key, physics in sorted(PHYSICS.items(), key=lambda item: item[0] != DEFAULT_PHYSICS):
        if name == "calibration":
            value: object = physics.calibration
        elif hasattr(scene, name):
            value = physics.scene.get(name, getattr(scene, name))
        else:
            value = physics.run.get(name, getattr(run, name))
        values.append(f"{key} {value}")
    return "default the physics' own: " + ", ".join(values)


def _writable_or_exit(out: Path) -> None:
    """Refuse, in one line and before any simulation, an ``--out`` that cannot be written.

    Its missing directories are made (as writing would make them); a probe file in
    the directory, removed at once, finds what permission bits alone do not (a
    read-only or pseudo file system, a path through a file).
    """
    import tempfile

    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out.parent):
            pass
    except OSError as exc:
        blocking = next((p for p in out.parents if p.exists() and not p.is_dir()), None)
        why = f"{blocking} is not a directory" if blocking else exc.strerror or str(exc)
        error = click.ClickException(f"--out {out}: cannot write there ({why})")
        error.exit_code = 2
        raise error from None


def _on_terminal() -> bool:
    """Whether standard error is a terminal (where a progress bar belongs)."""
    return sys.stderr.isatty()


@main.command()
@preset_option("default")
@click.option("--blasts", type=click.IntRange(min=0), default=20, show_default=True)
@click.option(
    "--epochs",
    type=click.IntRange(min=1),
    default=None,
    help="With --blasts 0: survey the quiet site this many times.",
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--peak-pressure",
    type=click.FloatRange(min=0),
    default=STUDY_PEAK_PRESSURE,
    show_default=True,
    help="Peak surface pressure of the pulse (Pa), before calibration.",
)
@click.option(
    "--calibration",
    type=click.FloatRange(min=0),
    default=None,
    help=f"Factor on the peak pressure for our model; {_physics_own('calibration')} "
    "(docs/SIMULATOR.md).",
)
@click.option(
    "--noise",
    type=click.FloatRange(min=0, min_open=True),
    default=0.02,
    show_default=True,
    help="GPR position uncertainty (m), written as position_sigma (gprwarn needs it > 0).",
)
@click.option(
    "--missing",
    type=click.FloatRange(0, 1, max_open=True),
    default=0.0,
    show_default=True,
    help="Fraction of blocks the survey fails to detect, per epoch.",
)
@click.option(
    "--particle-radius",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="Disk radius (m); default the preset's (default 0.625, coarse 1.25).",
)
@click.option("--site-id", default="synth", show_default=True)
@physics_option
@click.option(
    "--untracked",
    is_flag=True,
    help="Drop the block identities (block_tracking = none): each epoch's blocks "
    "dealt into slots in an order drawn afresh from --seed.",
)
@click.option(
    "--lattice",
    type=click.Choice(LATTICES),
    default=None,
    help="How the hexagonal packing lies: rows along x, or turned 90 degrees (columns), "
    f"whose roof can yield under its horizontal stress; {_physics_own('lattice')} "
    "(docs/SIMULATOR.md).",
)
@click.option(
    "--damage-threshold",
    type=click.FloatRange(0, 1, max_open=True),
    default=None,
    help="Blast damage for bonds loaded beyond this share of their strength; "
    f"{_physics_own('damage_threshold')}.",
)
@click.option(
    "--damage-rate",
    type=click.FloatRange(min=0),
    default=None,
    help=f"Damage per blast of a bond loaded to its strength; {_physics_own('damage_rate')}.",
)
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), required=True)
def blast(
    preset_name: str,
    blasts: int,
    epochs: int | None,
    seed: int,
    peak_pressure: float,
    calibration: float | None,
    noise: float,
    missing: float,
    particle_radius: float | None,
    site_id: str,
    physics: str,
    untracked: bool,
    lattice: str | None,
    damage_threshold: float | None,
    damage_rate: float | None,
    out: Path,
) -> None:
    """Simulate a blast sequence (or a quiet site) and write it as a survey file."""
    from synth.run import simulate

    if epochs is not None and blasts != 0:
        raise click.UsageError("--epochs is only for a quiet site (--blasts 0)")
    _writable_or_exit(out)
    scene = preset(preset_name)
    if particle_radius is not None:
        try:
            scene = scene.with_(particle_radius=particle_radius)
        except ValueError as exc:
            raise click.BadParameter(str(exc), param_hint="--particle-radius") from None
    config = RunConfig(blasts=blasts, pulse=Pulse(peak=peak_pressure), seed=seed)
    scene, config = with_physics(physics, scene, config)
    # What the command line says overrides the physics' own settings.
    if lattice is not None:
        scene = scene.with_(lattice=lattice)
    if calibration is not None:
        config = dataclasses.replace(
            config, pulse=dataclasses.replace(config.pulse, calibration=calibration)
        )
    overrides = {"damage_threshold": damage_threshold, "damage_rate": damage_rate}
    config = dataclasses.replace(
        config,
        **{k: v for k, v in overrides.items() if v is not None},  # type: ignore[arg-type]
    )
    bar_state: dict[str, object] = {}

    def progress(k: int, fraction: float) -> None:
        width = 30
        done = int(fraction * width)
        if bar_state.get("last") == (k, done):
            return
        bar_state["last"] = (k, done)
        sys.stderr.write(f"\rblast {k:2d}/{blasts} [{'#' * done}{'.' * (width - done)}]")
        sys.stderr.flush()
        bar_state["open"] = True

    def on_epoch(e: Epoch) -> None:
        if bar_state.pop("open", False):
            sys.stderr.write("\r" + " " * 50 + "\r")
        index = bar_state.get("epochs", 0)
        bar_state["epochs"] = index + 1  # type: ignore[operator]
        click.echo(
            f"epoch {index:2d} (blast {e.event}): "
            f"crown displacement {e.crown_displacement:.4f} m, "
            f"max {e.max_displacement:.4f} m, broken fraction {e.broken_fraction:.4f}, "
            f"settled in {e.settle_time:.2f} s" + ("" if e.settled else " (cap reached)")
        )

    try:
        survey = simulate(
            scene,
            dataclasses.replace(config),
            epochs=epochs,
            site_id=site_id,
            noise=noise,
            missing_fraction=missing,
            on_epoch=on_epoch,
            # A bar redrawn with carriage returns is for a person at a terminal; in
            # a log (cron, a campaign) it is noise, and the per-epoch lines say it all.
            progress=progress if _on_terminal() else None,
        )
    except SimulationError as exc:
        raise click.ClickException(f"{exc}; nothing written to {out}") from None
    from synth.output import write

    if untracked:
        from synth.untracked import without_identities

        # Its own stream: the shuffles never change the rock or its noise.
        survey = without_identities(survey, seed=seed)
    # Which of the named physics made the file (its settings are in the other attributes).
    survey.attrs["synth_physics"] = physics
    try:
        write(survey, out)
    except OSError as exc:
        raise click.ClickException(f"cannot write {out} ({exc}); nothing written") from None
    plural = "epoch" if survey.n_epochs == 1 else "epochs"
    click.echo(f"wrote {out} ({survey.n_epochs} {plural}, {survey.n_blocks} blocks)")


main.add_command(campaign)
