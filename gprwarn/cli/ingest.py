"""``gprwarn ingest``: survey files into the store.

The library does the work (:func:`gprwarn.site.ingest.ingest_paths`); this
module parses the options, reports each file and the summary, and exits.
"""

from __future__ import annotations

import os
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
    "'default' for the shipped one (its untracked twin for a site without block "
    "identities), or 'none' for the rules alone. A model trained on the other kind of "
    "site is not applied.",
)
@click.option(
    "--position-sigma",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    metavar="S",
    help="Position uncertainty in metres for files that give none (no position_sigma); "
    "a file's own always wins.",
)
@click.option(
    "--found-without-event-0",
    is_flag=True,
    help="Let a file without an event-0 epoch found a new site on its earliest epoch (for a "
    "survey that has no natural-state epoch); without it such a file is rejected until its "
    "site's event-0 file is in.",
)
@click.option(
    "-q",
    "--quiet",
    is_flag=True,
    help="Silent unless a file was stored, rejected or failed, or the batch stopped: then "
    "only those problems and the summary (for cron, which mails any output).",
)
@click.option(
    "-v",
    "--verbose",
    is_flag=True,
    help="Also list what the directory walk skipped: hidden entries, links to directories "
    "and files that are not *.nc or *.nc4.",
)
def ingest(**options: Any) -> None:
    """Ingest survey files, directories (every *.nc and *.nc4 below) and globs into the store.

    Each file is validated and stored whole in one transaction, or rejected
    with one line naming the file, the field and the rule. Files already
    ingested are recognised by content and skipped.

    Exit status: 0 every file stored or unchanged; 1 some file rejected (the
    others are stored); 2 usage error (also a --db URL of an unknown scheme,
    a postgresql:// URL without psycopg installed, or a server that cannot be
    reached or refuses the login); 3 the store answers but cannot be used, or
    the server was lost mid-batch (the batch stops; run it again);
    4 internal error (a bug: one line, no traceback; GPRWARN_DEBUG=1 shows
    it); 130 interrupted by Ctrl-C (what was stored is reported). When
    several apply: 130, then 3, then 4, then 1.
    """
    try:
        code = _ingest(**options)  # the options as click parsed them, by name
    except click.ClickException:
        raise  # a usage error: click prints it and exits 2
    except KeyboardInterrupt:  # before the first file: loading the model, walking the paths
        click.echo("gprwarn ingest: interrupted before any file was ingested", err=True)
        code = EXIT_INTERRUPTED
    except Exception as exc:
        if os.environ.get(DEBUG_VARIABLE):
            raise
        click.echo(f"gprwarn ingest: {_internal(exc)}", err=True)
        code = EXIT_INTERNAL
    if code:
        raise SystemExit(code)


#: Exit codes of ``gprwarn ingest`` (README, docs/MONITORING.md).
EXIT_OK, EXIT_REJECTED, EXIT_USAGE, EXIT_STORE, EXIT_INTERNAL = 0, 1, 2, 3, 4
#: 128 + SIGINT, what a shell reports for a job ended by Ctrl-C.
EXIT_INTERRUPTED = 130
#: Set to anything to get the traceback of an internal error instead of one line.
DEBUG_VARIABLE = "GPRWARN_DEBUG"


def _internal(exc: BaseException) -> str:
    return f"internal error (a bug in gprwarn): {type(exc).__name__}: {exc}"


def _plural(n: int, word: str, plural: str | None = None) -> str:
    return f"{n} {word if n == 1 else plural or word + 's'}"


def _ingest(
    paths: tuple[str, ...],
    db: str | None,
    replace: bool,
    jobs: int,
    region_size: int,
    band_z: float,
    critical_factor: float,
    count_margin: float | None,
    model: str,
    position_sigma: float | None,
    found_without_event_0: bool,
    quiet: bool,
    verbose: bool,
) -> int:
    """Run the batch, print what it did; the exit code."""
    from gprwarn.core import WarningSettings
    from gprwarn.exceptions import (
        IngestInterrupted,
        LearnedModelError,
        StoreConfigError,
        StoreError,
    )
    from gprwarn.learn.rule import model_setting
    from gprwarn.site.ingest import (
        FAILED,
        REJECTED,
        STORED,
        FileResult,
        expand_paths,
        ingest_paths,
    )
    from gprwarn.store import store_name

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
    skipped: list[tuple[str, str]] = []
    files = expand_paths(paths, on_skip=lambda path, why: skipped.append((path, why)))
    if verbose:
        for path, why in skipped:
            click.echo(f"skipped {path}: {why}")
    # "stored" counts the files that wrote an epoch: one whose epochs were all in
    # the store already (another file, or a concurrent process first) is unchanged.
    counts = {"stored": 0, "unchanged": 0, "rejected": 0, "failed": 0, "new": 0, "replaced": 0}
    tty = sys.stdout.isatty() and not quiet
    bar: Any = None

    touched: set[str] = set()

    def on_result(result: FileResult) -> None:
        touched.update([result.site_id] if result.site_id else [])
        if result.status == STORED and result.changed:
            counts["stored"] += 1
        elif result.status in (REJECTED, FAILED):
            counts[result.status] += 1
        else:
            counts["unchanged"] += 1
        counts["new"] += result.stored
        counts["replaced"] += result.replaced
        if result.status == REJECTED:
            click.echo(result.line(), err=True)
        elif result.status == FAILED:
            click.echo(f"gprwarn ingest: {result.message}", err=True)
            if os.environ.get(DEBUG_VARIABLE):
                click.echo(result.detail, err=True)
        elif not quiet and not tty:
            click.echo(result.line())
        if bar is not None:
            bar.update(1, result.path)

    def on_forecast_error(site_id: str, message: str) -> None:
        click.echo(f"gprwarn ingest: site {site_id}: no forecast: {message}", err=True)

    started = time.perf_counter()
    code = EXIT_OK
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
                    position_sigma=position_sigma,
                    found_without_event_0=found_without_event_0,
                    on_forecast_error=on_forecast_error,
                )
        else:
            ingest_paths(
                db,
                files,
                replace=replace,
                jobs=jobs,
                settings=settings,
                on_result=on_result,
                position_sigma=position_sigma,
                found_without_event_0=found_without_event_0,
                on_forecast_error=on_forecast_error,
            )
    except IngestInterrupted:
        code = EXIT_INTERRUPTED
    except StoreConfigError as exc:
        # The --db value itself cannot name a usable store here: a usage error.
        click.echo(f"gprwarn ingest: {exc}", err=True)
        code = EXIT_USAGE
    except (StoreError, sqlite3.Error) as exc:
        # sqlite3.Error: mid-batch (a read-only store file, a full disk, a lock held
        # for minutes); the store's own errors already name it.
        message = str(exc) if isinstance(exc, StoreError) else f"{store_name(db)}: {exc}"
        click.echo(f"gprwarn ingest: {message}", err=True)
        code = EXIT_STORE
    except Exception as exc:
        if os.environ.get(DEBUG_VARIABLE):
            raise
        click.echo(f"gprwarn ingest: {_internal(exc)}", err=True)
        code = EXIT_INTERNAL
    elapsed = time.perf_counter() - started
    _say_not_applied(db, touched, region_size, band_z, critical_factor, count_margin, chosen)
    handled = sum(counts[k] for k in ("stored", "unchanged", "rejected", "failed"))
    if code == EXIT_OK:
        code = EXIT_INTERNAL if counts["failed"] else EXIT_REJECTED if counts["rejected"] else 0
    quiet_ok = code == EXIT_OK and not counts["stored"]
    if quiet and quiet_ok:
        return code
    epochs = _plural(counts["new"], "new epoch")
    if counts["replaced"]:
        epochs += f", {counts['replaced']} replaced"
    summary = (
        f"{_plural(len(files), 'file')}: {counts['stored']} stored ({epochs}), "
        f"{counts['unchanged']} unchanged, {counts['rejected']} rejected"
    )
    if counts["failed"]:
        summary += f", {counts['failed']} failed"
    if handled < len(files):
        summary += f", {len(files) - handled} not ingested"
        if code == EXIT_INTERRUPTED:
            summary += " (interrupted)"
    summary += f", in {elapsed:.1f} s"
    if skipped and not verbose:
        summary += f"; {_plural(len(skipped), 'other entry', 'other entries')} skipped (-v lists)"
    click.echo(summary, err=tty)
    return code


def _say_not_applied(db: str | None, site_ids: set[str], *values: Any) -> None:
    """One line (stderr) per existing site that kept its own values of options given."""
    from click.core import ParameterSource

    from gprwarn.site.settings import INGEST_SETTINGS, not_applied_lines

    ctx = click.get_current_context()
    given = {
        name: value
        for name, value in zip(INGEST_SETTINGS, values, strict=True)
        if ctx.get_parameter_source(name) is not ParameterSource.DEFAULT
    }
    for line in not_applied_lines(db, site_ids, given):
        click.echo(f"gprwarn ingest: {line}", err=True)
