"""``gprwarn ingest``: survey files into the store.

The library does the work (:func:`gprwarn.site.ingest.ingest_paths`); this
module parses the options, reports each file and the summary, and exits.
"""

from __future__ import annotations

import sqlite3
import sys
import time
from typing import Any

import click

from gprwarn.cli.options import db_option, jobs_option


@click.command()
@click.argument("paths", nargs=-1, required=True)
@db_option
@click.option("--replace", is_flag=True, help="Replace stored epochs whose content differs.")
@jobs_option("Worker processes (netCDF is not thread-safe, so processes, not threads).")
@click.option(
    "--region-size",
    type=click.IntRange(min=3),
    default=42,
    show_default=True,
    help="Blocks in the region of interest of a new site.",
)
@click.option(
    "--band-z",
    type=click.FloatRange(min=0, min_open=True),
    default=4.0,
    show_default=True,
    help="Noise band half-width in standard deviations, for a new site.",
)
@click.option(
    "--critical-factor",
    type=click.FloatRange(min=1),
    default=3.0,
    show_default=True,
    help="CRITICAL when the drop exceeds this many noise bands, for a new site.",
)
@click.option(
    "--count-margin",
    type=click.FloatRange(min=0),
    default=None,
    help="WARNING when the H1 count exceeds its noise band by more than this, for a new site "
    "(off by default).",
)
@click.option(
    "--model",
    "model",
    default="default",
    show_default=True,
    metavar="FILE|default|none",
    help="Learned model joining the rules for a new site: a model file (gprwarn train), "
    "'default' for the shipped one, or 'none' for the rules alone.",
)
@click.option(
    "--found-without-event-0",
    is_flag=True,
    help="Let a file without an event-0 epoch found a new site on its earliest epoch (for a "
    "survey that has no natural-state epoch); without it such a file is rejected until its "
    "site's event-0 file is in.",
)
@click.option("-q", "--quiet", is_flag=True, help="Print only rejections and the summary.")
def ingest(
    paths: tuple[str, ...],
    db: str | None,
    replace: bool,
    jobs: int,
    region_size: int,
    band_z: float,
    critical_factor: float,
    count_margin: float | None,
    model: str,
    found_without_event_0: bool,
    quiet: bool,
) -> None:
    """Ingest survey files, directories (every *.nc below) and globs into the store.

    Each file is validated and stored whole in one transaction, or rejected
    with one line naming the file, the field and the rule. Files already
    ingested are recognised by content and skipped.

    Exit status: 0 when every file was stored or unchanged, 1 when any file
    was rejected (the others are still stored), 2 for a usage error.
    """
    from gprwarn.core import WarningSettings
    from gprwarn.exceptions import LearnedModelError, StoreError
    from gprwarn.learn.rule import model_setting
    from gprwarn.site.ingest import REJECTED, expand_paths, ingest_paths
    from gprwarn.store import resolve_db_path

    try:
        chosen = model_setting(model)  # loaded once now: a bad model fails before any file
    except LearnedModelError as exc:
        raise click.BadParameter(str(exc), param_hint="--model") from None
    settings = WarningSettings(
        region_size=region_size,
        band_z=band_z,
        critical_factor=critical_factor,
        count_margin=count_margin,
        extra={"model": chosen},
    )
    files = expand_paths(paths)
    counts = {"stored": 0, "unchanged": 0, "rejected": 0, "epochs": 0}
    tty = sys.stdout.isatty() and not quiet
    bar: Any = None

    def on_result(result: Any) -> None:
        counts[result.status] += 1
        counts["epochs"] += result.stored + result.replaced
        if result.status == REJECTED:
            click.echo(result.line(), err=True)
        elif not quiet and not tty:
            click.echo(result.line())
        if bar is not None:
            bar.update(1, result.path)

    started = time.perf_counter()
    try:
        if tty:
            with click.progressbar(length=len(files), label="ingest", show_pos=True) as bar:
                ingest_paths(
                    db,
                    files,
                    replace=replace,
                    jobs=jobs,
                    settings=settings,
                    on_result=on_result,
                    found_without_event_0=found_without_event_0,
                )
        else:
            ingest_paths(
                db,
                files,
                replace=replace,
                jobs=jobs,
                settings=settings,
                on_result=on_result,
                found_without_event_0=found_without_event_0,
            )
    except (StoreError, sqlite3.Error) as exc:
        # sqlite3.Error: mid-batch (a read-only store file, a full disk, a lock held
        # for minutes); the store's own errors already name it.
        message = str(exc) if isinstance(exc, StoreError) else f"{resolve_db_path(db)}: {exc}"
        click.echo(f"gprwarn ingest: {message}", err=True)
        raise SystemExit(1) from None
    elapsed = time.perf_counter() - started
    click.echo(
        f"{len(files)} files: {counts['stored']} stored ({counts['epochs']} new epochs), "
        f"{counts['unchanged']} unchanged, {counts['rejected']} rejected, in {elapsed:.1f} s",
        err=tty,
    )
    if counts["rejected"]:
        raise SystemExit(1)
