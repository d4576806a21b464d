"""``gprwarn ingest``, ``status``, ``history`` and ``report``: the monitoring commands.

``status`` runs from cron every few minutes, so this module imports only
click at load time, and ``status``/``history`` import only the store and the
rule levels (sqlite3, json): not even numpy, and never scipy, ripser, xarray
or matplotlib.
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any

import click

from gprwarn.cli.options import db_option, jobs_option, json_option, parse_duration

# ---------------------------------------------------------------- ingest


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
                    db, files, replace=replace, jobs=jobs, settings=settings, on_result=on_result
                )
        else:
            ingest_paths(
                db, files, replace=replace, jobs=jobs, settings=settings, on_result=on_result
            )
    except StoreError as exc:
        click.echo(f"gprwarn ingest: {exc}", err=True)
        raise SystemExit(1) from None
    elapsed = time.perf_counter() - started
    click.echo(
        f"{len(files)} files: {counts['stored']} stored ({counts['epochs']} new epochs), "
        f"{counts['unchanged']} unchanged, {counts['rejected']} rejected, in {elapsed:.1f} s",
        err=tty,
    )
    if counts["rejected"]:
        raise SystemExit(1)


# ---------------------------------------------------------------- status


def _status_line(s: dict[str, Any]) -> str:
    if "latest_epoch" not in s:
        return f"{s['level']} {s['site_id']}: {s['reason']}"
    band = "unknown" if s["noise_band_high"] is None else f"{s['noise_band_high']:.2%}"
    event = "" if s["event"] is None else f" (event {s['event']})"
    return (
        f"{s['level']} {s['site_id']}: epoch {s['latest_epoch']}{event}, longest H1 bar "
        f"{s['h1_longest_length']:.3f} m (reference {s['reference_h1_longest_length']:.3f} m), "
        f"drop {s['relative_drop']:.2%} (noise band {band}), {s['h1_count']:g} H1 bars: "
        f"{s['reason']}"
    )


def _perfdata(s: dict[str, Any]) -> str:
    """Monitoring-plugin performance data: 'label'=value[UOM];warn;crit;min;max."""
    if "latest_epoch" not in s:
        return ""
    label = s["site_id"].replace("'", "''")

    def pct(value: float | None) -> str:
        return "" if value is None else f"{100 * value:.4g}"

    def above(value: float | None) -> str:
        # Plugin range "~:X" alerts above X only: a negative drop (the hole a
        # little larger than at the reference, from noise) is no alarm, as a
        # bare "X" (alert outside 0..X) would make it.
        return "" if value is None else f"~:{pct(value)}"

    return " ".join(
        [
            f"'{label} h1_drop'={pct(s['relative_drop'])}%;{above(s['noise_band_high'])};"
            f"{above(s['critical_drop'])};;",
            f"'{label} h1_longest'={s['h1_longest_length']:.4f};;;0;",
            f"'{label} h1_count'={s['h1_count']:g};;;0;",
            f"'{label} missing'={s['n_missing']};;;0;{s['n_region']}",
        ]
    )


@click.command()
@click.argument("sites", nargs=-1)
@db_option
@json_option("One JSON object per site, in a list.")
@click.option("--perfdata", is_flag=True, help="Append monitoring-plugin performance data.")
@click.option(
    "--max-age",
    default=None,
    metavar="DURATION",
    help="UNKNOWN when the latest survey is older (90s, 15m, 36h, 2d, 1w).",
)
def status(
    sites: tuple[str, ...], db: str | None, as_json: bool, perfdata: bool, max_age: str | None
) -> None:
    """The warning level of each site (all sites when none is named).

    Exit status follows the monitoring-plugin convention, the worst over the
    sites shown: 0 OK, 1 WARNING, 2 CRITICAL, 3 UNKNOWN (CRITICAL is worst,
    then WARNING, then UNKNOWN).
    """
    from gprwarn.core import Level, severity, worst
    from gprwarn.exceptions import StoreError
    from gprwarn.site.status import site_status
    from gprwarn.store import open_store, resolve_db_path

    max_age_s = None if max_age is None else parse_duration(max_age)
    try:
        store = open_store(db, create=False)
    except StoreError as exc:
        _unknown_exit(str(exc), as_json)
    with store:
        wanted = list(sites) or store.site_ids()
        if not wanted:
            _unknown_exit(f"the store {resolve_db_path(db)} holds no site yet", as_json)
        rows = [site_status(store, s, max_age_s=max_age_s) for s in wanted]
    level = worst([Level[r["level"]] for r in rows])
    if as_json:
        click.echo(json.dumps(rows, indent=2))
    else:
        rows.sort(key=lambda r: (-severity(r["level"]), r["site_id"]))
        lines = [_status_line(r) for r in rows]
        if perfdata:
            # The plugin convention reads performance data after the first line's '|'.
            perf = " ".join(p for p in (_perfdata(r) for r in rows) if p)
            lines[0] = f"{lines[0]} | {perf}"
        click.echo("\n".join(lines))
    raise SystemExit(int(level))


def _unknown_exit(reason: str, as_json: bool) -> None:
    if as_json:
        click.echo(json.dumps([{"site_id": None, "level": "UNKNOWN", "reason": reason}]))
    else:
        click.echo(f"UNKNOWN: {reason}")
    raise SystemExit(3)


# ---------------------------------------------------------------- history


@click.command()
@click.argument("site")
@db_option
@click.option("--csv", "as_csv", is_flag=True, help="Comma-separated values, one row an epoch.")
@json_option("A JSON list, one object an epoch.")
def history(site: str, db: str | None, as_csv: bool, as_json: bool) -> None:
    """Every epoch of SITE, in time order: its features and its level.

    Exit status 0, or 1 when the site is not in the store.
    """
    from gprwarn.site.status import history_rows
    from gprwarn.store import open_store

    if as_csv and as_json:
        raise click.UsageError("give at most one of --csv and --json")
    with open_store(db, create=False) as store:
        rows = history_rows(store, site)
    if not rows:
        click.echo(f"gprwarn history: site {site!r} is not in the store", err=True)
        raise SystemExit(1)
    if as_json:
        click.echo(json.dumps(rows, indent=2))
    elif as_csv:
        import csv

        # Epochs need not carry the same extras (only gappy ones carry the
        # same-blocks reference), so the columns are the union, in first-seen order.
        columns = list(dict.fromkeys(key for row in rows for key in row))
        writer = csv.DictWriter(sys.stdout, fieldnames=columns, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    else:
        click.echo(
            f"{'time':<21} {'event':>5} {'level':<8} {'H1 longest':>10} {'drop':>7} "
            f"{'band':>6} {'H1':>3}  reason"
        )
        for r in rows:
            band = "" if r["noise_band_high"] is None else f"{r['noise_band_high']:.2%}"
            event = "" if r["event"] is None else r["event"]
            click.echo(
                f"{r['time']:<21} {event:>5} {r['level']:<8} "
                f"{r.get('h1_longest_length', float('nan')):>10.3f} "
                f"{r['relative_drop']:>7.2%} {band:>6} {r.get('h1_count', 0):>3g}  {r['reason']}"
            )


# ---------------------------------------------------------------- report


@click.command()
@click.argument("site")
@db_option
@click.option(
    "-o",
    "--out",
    "out_dir",
    required=True,
    type=click.Path(file_okay=False),
    help="Directory for the PNG files and index.html.",
)
@click.option(
    "--epoch",
    "epochs",
    multiple=True,
    metavar="TIME",
    help="Draw the barcode of this epoch (ISO time); repeatable. Default: the "
    "reference, the first epoch of each new level, and the latest.",
)
def report(site: str, db: str | None, out_dir: str, epochs: tuple[str, ...]) -> None:
    """Pictures of SITE for an engineer: barcodes, longest H1 bar and H1 count over time.

    Exit status 0, or 1 when the site is not in the store.
    """
    from gprwarn.exceptions import ReportError
    from gprwarn.report import make_report
    from gprwarn.store import open_store

    with open_store(db, create=False) as store:
        try:
            index = make_report(store, site, out_dir, epochs=list(epochs) or None)
        except ReportError as exc:
            click.echo(f"gprwarn report: {exc}", err=True)
            raise SystemExit(1) from None
    click.echo(f"wrote {index}")


@click.command()
@click.argument("sites", nargs=-1, required=True)
@db_option
@click.option("--yes", is_flag=True, help="Do not ask for confirmation (scripts).")
def forget(sites: tuple[str, ...], db: str | None, yes: bool) -> None:
    """Remove sites, their epochs and the record of their files from the store.

    For a site founded on the wrong epoch (its first file had no event 0):
    forget it, then ingest its files again. All the named sites go in one
    transaction, or none when one of them is unknown.
    """
    from gprwarn.exceptions import StoreError
    from gprwarn.store import open_store, resolve_db_path

    path = resolve_db_path(db)
    try:
        store = open_store(db, create=False)
    except StoreError as exc:
        raise click.ClickException(str(exc)) from None
    with store:
        unknown = [s for s in sites if store.get_site(s) is None]
        if unknown:
            names = ", ".join(repr(s) for s in unknown)
            raise click.ClickException(f"{path}: no site {names}; nothing removed")
        if not yes:
            click.confirm(
                f"Remove {', '.join(sites)} and all their epochs from {path}?", abort=True
            )
        with store.transaction():
            gone = {s: store.delete_site(s) for s in sites}
    for site_id, epochs in gone.items():
        click.echo(f"forgot site {site_id}: {epochs} epochs removed from {path}")
