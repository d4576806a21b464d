"""``gprwarn status`` and ``gprwarn history``: what the store says, for people and monitors.

``status`` runs from cron every few minutes: this module imports click at load
time and, when run, only the store, the warning core and
:mod:`gprwarn.site.status` (sqlite3, json): never numpy, scipy, ripser, xarray
or matplotlib (tests/test_architecture.py checks it).
"""

from __future__ import annotations

import json
import sqlite3
import sys
from typing import Any, NoReturn

import click

from gprwarn.cli.options import db_option, json_option, parse_duration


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
        # Read-only: a store in a directory cron's user cannot write is still read,
        # and a mistyped --db is "no such store", not an empty store.
        with open_store(db, read_only=True) as store:
            wanted = list(sites) or store.site_ids()
            if not wanted:
                _unknown_exit(f"the store {resolve_db_path(db)} holds no site yet", as_json)
            rows = [site_status(store, s, max_age_s=max_age_s) for s in wanted]
    except StoreError as exc:
        _unknown_exit(str(exc), as_json)
    except sqlite3.Error as exc:
        _unknown_exit(f"{resolve_db_path(db)}: {exc}", as_json)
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


def _unknown_exit(reason: str, as_json: bool) -> NoReturn:
    if as_json:
        click.echo(json.dumps([{"site_id": None, "level": "UNKNOWN", "reason": reason}]))
    else:
        click.echo(f"UNKNOWN: {reason}")
    raise SystemExit(3)


@click.command()
@click.argument("site")
@db_option
@click.option("--csv", "as_csv", is_flag=True, help="Comma-separated values, one row an epoch.")
@json_option("A JSON list, one object an epoch.")
def history(site: str, db: str | None, as_csv: bool, as_json: bool) -> None:
    """Every epoch of SITE, in time order: its features and its level.

    Exit status 0, or 1 when the site is not in the store.
    """
    from gprwarn.exceptions import StoreError
    from gprwarn.site.status import history_rows
    from gprwarn.store import open_store, resolve_db_path

    if as_csv and as_json:
        raise click.UsageError("give at most one of --csv and --json")
    try:
        with open_store(db, read_only=True) as store:
            rows = history_rows(store, site)
    except (StoreError, sqlite3.Error) as exc:
        message = str(exc) if isinstance(exc, StoreError) else f"{resolve_db_path(db)}: {exc}"
        click.echo(f"gprwarn history: {message}", err=True)
        raise SystemExit(1) from None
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
