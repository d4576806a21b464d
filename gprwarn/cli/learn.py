"""``gprwarn train`` and ``gprwarn evaluate``: the learned warning model on labelled surveys."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import click

from gprwarn.cli.options import jobs_option, json_option, scheduler_option


def _sequences(command: str, paths: tuple[str, ...], jobs: int, scheduler: str | None) -> Any:
    from gprwarn.exceptions import ClusterError, DistributedMissing
    from gprwarn.learn.dataset import load_sequences

    try:
        return load_sequences(list(paths), jobs=jobs, scheduler=scheduler)
    except ValueError as exc:
        click.echo(f"REJECTED {exc}", err=True)
        raise SystemExit(1) from None
    except ClusterError as exc:  # a usage error when it is what to install
        click.echo(f"gprwarn {command}: {exc}", err=True)
        raise SystemExit(2 if isinstance(exc, DistributedMissing) else 1) from None


@click.command()
@click.argument("paths", nargs=-1, required=True)
@click.option(
    "-o",
    "--output",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    help="Model file to write (JSON).",
)
@click.option("--name", default="model", show_default=True, help="Rule name of its findings.")
@click.option(
    "--input-version",
    type=click.IntRange(1, 2),
    default=1,
    show_default=True,
    help="The inputs the model reads: 1 the topology alone (the shipped model), "
    "2 also the movement channel (docs/EVALUATION.md, 'Model inputs').",
)
@click.option(
    "--false-alarm-target",
    type=click.FloatRange(0.0, 1.0),
    default=0.01,
    show_default=True,
    help="Share of the training epochs labelled stable the operating point lets alarm "
    "(the shipped untracked model: 0).",
)
@jobs_option(
    "Worker processes for the barcodes of the files (with --scheduler local: the cluster's)."
)
@scheduler_option
def train(
    paths: tuple[str, ...],
    output: Path,
    name: str,
    input_version: int,
    false_alarm_target: float,
    jobs: int,
    scheduler: str | None,
) -> None:
    """Train the learned warning model on labelled survey files (campaigns) in PATHS.

    Labels come from the files' ground truth (truth_crown_displacement and
    truth_broken_fraction, or a user-given truth_state), as gprwarn.learn.labels defines.
    """
    from gprwarn.exceptions import LabelError
    from gprwarn.learn.model import save_learned_model
    from gprwarn.learn.model import train as fit

    sequences = _sequences("train", paths, jobs, scheduler)
    try:
        model = fit(
            sequences,
            name=name,
            input_version=input_version,
            false_alarm_target=false_alarm_target,
        )
    except (LabelError, ValueError) as exc:
        click.echo(f"cannot train: {exc}", err=True)
        raise SystemExit(1) from None
    save_learned_model(model, output)
    info = model.info
    states = ", ".join(f"{k} {v}" for k, v in info["epochs_per_state"].items())
    kind = "" if model.block_tracking == "tracked" else " of sites without block identities"
    click.echo(
        f"wrote {output}: {info['sequences']} sequences{kind}, {info['epochs']} epochs "
        f"({states}); "
        f"gamma {info['gamma']:.3g}, sigma {info['sigma']:.3g} (chosen on folds of whole "
        f"sequences: error {info['grouped_error']:.1%}; leave-one-out error "
        f"{info['loo_error']:.1%}; the leave-one-out point gamma "
        f"{info['loo_point']['gamma']:.3g}, sigma {info['loo_point']['sigma']:.3g} errs "
        f"{info['loo_point']['grouped_error']:.1%} on the same folds)"
    )


@click.command()
@click.argument("paths", nargs=-1, required=True)
@click.option(
    "--model",
    "model_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Model file (default: the shipped model; for files that are all without block "
    "identities, the shipped untracked model).",
)
@json_option("Print one JSON document.")
@jobs_option(
    "Worker processes for the barcodes of the files (with --scheduler local: the cluster's)."
)
@scheduler_option
def evaluate(
    paths: tuple[str, ...],
    model_path: str | None,
    as_json: bool,
    jobs: int,
    scheduler: str | None,
) -> None:
    """Score the learned model and two simple alarms on labelled survey files in PATHS.

    Prints the per-epoch confusion tables, the detection of collapse-imminent
    epochs, false alarms on quiet sequences, and lead times (docs/EVALUATION.md).
    """
    from gprwarn.exceptions import LabelError, LearnedModelError, ModelFileError
    from gprwarn.learn import evaluate as ev
    from gprwarn.learn.model import load_learned_model
    from gprwarn.learn.rule import default_model_path
    from gprwarn.plainfile import jsonable

    def load(path: str) -> Any:
        try:
            return load_learned_model(path)
        except (LearnedModelError, ModelFileError) as exc:
            click.echo(f"INVALID {exc}", err=True)
            raise SystemExit(1) from None

    model = load(model_path) if model_path else None  # a bad model fails before any file
    sequences = _sequences("evaluate", paths, jobs, scheduler)
    path = model_path
    if model is None:
        # The shipped model of the sites' kind: untracked files get the untracked one.
        untracked = bool(sequences) and all(not s.reference.tracked for s in sequences)
        path = str(default_model_path("none" if untracked else "tracked"))
        model = load(path)
    try:
        result = ev.evaluate_sequences(model, sequences)
    except LabelError as exc:
        click.echo(f"cannot evaluate: {exc}", err=True)
        raise SystemExit(1) from None
    if as_json:
        data = ev.to_dict(result)
        click.echo(json.dumps(jsonable(data), indent=2, allow_nan=False))
        return
    out = sys.stdout
    out.write(
        f"{len(result.sequences)} sequences: {len(result.collapsing)} collapsing, "
        f"{len(result.quiet)} quiet; model {path}\n\n"
    )
    out.write(ev.summary_table(result) + "\n\n")
    for name in ev.methods(result):  # every row of the summary, diagnostics included
        out.write(
            f"{name}: true state against level\n{ev.confusion_table(result.scores[name])}\n\n"
        )
    out.write("lead times (epochs before collapse)\n" + ev.lead_table(result) + "\n")
