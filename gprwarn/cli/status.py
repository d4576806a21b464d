"""``gprwarn status``, ``history`` and ``export-metrics``: what the store says, for people and
monitors.

``status`` runs from cron every few minutes: this module imports click at load
time and, when run, only the store, the warning core, :mod:`gprwarn.site.status`
and :mod:`gprwarn.site.metrics` (sqlite3, json): never numpy, scipy, ripser,
xarray, matplotlib or a Prometheus client (tests/test_architecture.py checks it).
"""

from __future__ import annotations

import json
import re
import sys
from decimal import Decimal
from typing import Any, NoReturn

import click

from gprwarn.cli.options import db_option, json_option, parse_duration, stale_options


class PluginCommand(click.Command):
    """A click command whose usage errors exit 3 (UNKNOWN), in one line, on stdout.

    A monitoring system reads a plugin's exit code as its level, and 2 is
    CRITICAL: a typo in a check's options must not page the person on call
    about a tunnel. The plugin convention gives 3, UNKNOWN, to a check that
    could not run, and shows its first line of output.
    """

    def make_context(
        self,
        info_name: str | None,
        args: list[str],
        parent: click.Context | None = None,
        **extra: Any,
    ) -> click.Context:
        try:
            return super().make_context(info_name, args, parent=parent, **extra)
        except click.UsageError as exc:
            _usage_exit(exc)

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except click.UsageError as exc:  # a bad value checked in the command (--max-age)
            _usage_exit(exc)


def _usage_exit(exc: click.UsageError) -> NoReturn:
    message = " ".join(exc.format_message().split())
    click.echo(f"UNKNOWN: gprwarn status: {message} (see gprwarn status --help)")
    raise SystemExit(3)


def _one_line(text: str) -> str:
    """``text`` on one line: a newline in a site id must not start another site's line."""
    return " ".join(text.splitlines())


def _fmt(value: float | None, spec: str, unknown: str = "unknown") -> str:
    return unknown if value is None else format(value, spec)


def _metres(value: float | None) -> str:
    return "" if value is None else " m"


def _status_line(s: dict[str, Any]) -> str:
    if s["latest_epoch"] is None:
        return _one_line(f"{s['level']} {s['site_id']}: {s['reason']}")
    band = _fmt(s["noise_band_high"], ".2%")
    event = "" if s["event"] is None else f" (event {s['event']})"
    # An untracked site's drop is of the longest bar's death (docs/TOPOLOGY.md).
    measure = " (drop of its death)" if s["block_tracking"] == "none" else ""
    untracked = ", untracked" if s["block_tracking"] == "none" else ""
    return _one_line(
        f"{s['level']} {s['site_id']}{untracked}: epoch {s['latest_epoch']}{event}, "
        "longest H1 bar "
        f"{_fmt(s['h1_longest_length'], '.3f')}{_metres(s['h1_longest_length'])} "
        f"(reference {_fmt(s['reference_h1_longest_length'], '.3f')}"
        f"{_metres(s['reference_h1_longest_length'])}){measure}, "
        f"drop {_fmt(s['relative_drop'], '.2%')} (noise band {band}), "
        f"{_fmt(s['h1_count'], 'd', '?')} H1 bars: {s['reason']}"
        + (f"; forecast: {s['forecast']}" if s["level"] == "WARNING" and s["forecast"] else "")
    )


def _fixed(value: float, digits: int = 4) -> str:
    """``value`` to ``digits`` significant digits in fixed notation (never ``1e-05``).

    The plugin guidelines allow only ``[-0-9.]`` in a value or threshold, and
    a tiny noise band (a site with a very small ``position_sigma``) printed as
    ``1.5e-05`` was rejected by the tools that parse them.
    """
    text = format(Decimal(f"{value:.{digits}g}"), "f")
    return text.rstrip("0").rstrip(".") if "." in text else text


def _label(site_id: str, measure: str) -> str:
    """A performance-data label, quoted: no ``=``, ``|`` or line break, quotes doubled.

    The plugin guidelines: a label may hold any character but ``=`` and
    ``'`` (written ``''``) and is quoted when it has spaces; a ``|`` would
    split the output and a line break would end the first line.
    """
    safe = re.sub(r"[=|\r\n]", "_", f"{site_id} {measure}").replace("'", "''")
    return f"'{safe}'"


def _perfdata(s: dict[str, Any]) -> str:
    """Monitoring-plugin performance data: 'label'=value[UOM];warn;crit;min;max.

    ``U`` where the value is unknown (the plugin guidelines' word for it): an
    epoch the tool cannot judge (too gappy, no noise band) is published as
    unknown, not as the 100 % drop its barcode of too few blocks gives.
    """
    if s["latest_epoch"] is None:
        return ""
    site, judged = s["site_id"], bool(s["usable"])

    def pct(value: float | None) -> str:
        return "" if value is None else _fixed(100 * value)

    def above(value: float | None) -> str:
        # Plugin range "~:X" alerts above X only: a negative drop (the hole a
        # little larger than at the reference, from noise) is no alarm, as a
        # bare "X" (alert outside 0..X) would make it.
        return "" if value is None else f"~:{pct(value)}"

    drop = "U" if s["relative_drop"] is None else f"{pct(s['relative_drop'])}%"
    longest = s["h1_longest_length"]
    longest_text = f"{longest:.4f}" if judged and longest is not None else "U"
    count = s["h1_count"]
    count_text = str(count) if judged and count is not None else "U"
    return " ".join(
        [
            f"{_label(site, 'h1_drop')}={drop};{above(s['noise_band_high'])};"
            f"{above(s['critical_drop'])};;",
            f"{_label(site, 'h1_longest')}={longest_text};;;0;",
            f"{_label(site, 'h1_count')}={count_text};;;0;",
            f"{_label(site, 'missing')}={s['n_missing']};;;0;{s['n_region']}",
            # Epochs to CRITICAL by the stored forecast: U where there is none (not
            # WARNING or CRITICAL, or no number within the horizon).
            f"{_label(site, 'critical_in')}="
            f"{'U' if s['critical_in'] is None else s['critical_in']};;;0;",
        ]
    )


@click.command(cls=PluginCommand)
@click.argument("sites", nargs=-1)
@db_option
@json_option("One JSON object per site, in a list; every object has every key (null: unknown).")
@click.option("--perfdata", is_flag=True, help="Append monitoring-plugin performance data.")
@click.option(
    "--openmetrics",
    is_flag=True,
    help="Print Prometheus metrics instead of lines: the text format node_exporter's "
    "textfile collector reads, also valid OpenMetrics 1.0 (it ends with '# EOF'). Same "
    "exit status. For a file written atomically: gprwarn export-metrics.",
)
@stale_options
def status(
    sites: tuple[str, ...],
    db: str | None,
    as_json: bool,
    perfdata: bool,
    openmetrics: bool,
    max_age: str | None,
    stale_level: str | None,
) -> None:
    """The warning level of each site (all sites when none is named).

    Exit status follows the monitoring-plugin convention, the worst over the
    sites shown: 0 OK, 1 WARNING, 2 CRITICAL, 3 UNKNOWN (CRITICAL is worst,
    then WARNING, then UNKNOWN). A usage error, a store that cannot be read
    or any other failure is UNKNOWN too: exit 3, one line.
    """
    if openmetrics and (as_json or perfdata):
        raise click.UsageError("--openmetrics goes with neither --json nor --perfdata")
    max_age_s = None if max_age is None else parse_duration(max_age)
    try:
        rows = _status_rows(sites, db, max_age_s, stale_level)
    except Exception as exc:
        from gprwarn.cli.errors import describe

        _unknown_exit(f"gprwarn status: {describe(exc)}", as_json, openmetrics)
    if not rows:
        if openmetrics:
            # An empty store is a true state: metrics of no site (its level is UNKNOWN).
            click.echo(_metrics_text([]), nl=False)
            raise SystemExit(3)
        from gprwarn.store import store_name

        _unknown_exit(f"the store {store_name(db)} holds no site yet", as_json)
    from gprwarn.core import Level, severity, worst

    level = worst([Level[r["level"]] for r in rows])
    if as_json:
        click.echo(json.dumps(rows, indent=2, allow_nan=False))
    elif openmetrics:
        click.echo(_metrics_text(rows), nl=False)
    else:
        rows.sort(key=lambda r: (-severity(r["level"]), r["site_id"]))
        lines = [_status_line(r) for r in rows]
        if perfdata:
            # The plugin convention reads performance data after the first line's
            # '|': none may come before it, and none at all means no separator.
            lines = [line.replace("|", "/") for line in lines]
            perf = " ".join(p for p in (_perfdata(r) for r in rows) if p)
            if perf:
                lines[0] = f"{lines[0]} | {perf}"
        click.echo("\n".join(lines))
    raise SystemExit(int(level))


def _metrics_text(rows: list[dict[str, Any]]) -> str:
    from gprwarn import __version__
    from gprwarn.site.metrics import metrics_text

    return metrics_text(rows, __version__)


def _status_rows(
    sites: tuple[str, ...], db: str | None, max_age_s: float | None, stale_level: str | None
) -> list[dict[str, Any]]:
    """The status rows of the named sites (all when none; none in an empty store).

    Raises
    ------
    StoreError
        When the store cannot be opened or read.
    """
    from gprwarn.site.status import StatusReads, site_status
    from gprwarn.store import open_store

    # Read-only: a store in a directory cron's user cannot write is still read,
    # and a mistyped --db is "no such store", not an empty store.
    with open_store(db, read_only=True) as store:
        wanted = list(sites) or store.site_ids()
        reads = StatusReads(store, wanted)  # every site's rows in three queries
        return [
            site_status(reads, s, max_age_s=max_age_s, stale_level=stale_level) for s in wanted
        ]


def _unknown_exit(reason: str, as_json: bool, openmetrics: bool = False) -> NoReturn:
    if as_json:
        from gprwarn.site.status import blank_status

        click.echo(json.dumps([blank_status(None, "UNKNOWN", reason)]))
    elif openmetrics:
        # Nothing on stdout: a half-true exposition would be scraped as the truth.
        click.echo(f"UNKNOWN: {_one_line(reason)}", err=True)
    else:
        click.echo(f"UNKNOWN: {_one_line(reason)}")
    raise SystemExit(3)


@click.command("export-metrics")
@click.argument("file", type=click.Path(dir_okay=False))
@click.argument("sites", nargs=-1)
@db_option
@stale_options
def export_metrics(
    file: str,
    sites: tuple[str, ...],
    db: str | None,
    max_age: str | None,
    stale_level: str | None,
) -> None:
    """Write the Prometheus metrics of each site (all when none is named) to FILE, atomically.

    The text is what ``gprwarn status --openmetrics`` prints: the format
    node_exporter's textfile collector reads (name FILE ``*.prom`` in its
    directory). FILE is replaced whole, through a temporary file in its
    directory, or not at all.

    Exit status 0 when FILE is written, whatever the levels (they are in the
    file); 1 when the store cannot be read or FILE cannot be written (one
    line, ``gprwarn export-metrics: ...``; FILE stays as it was); 2 a usage
    error.
    """
    from gprwarn.cli.errors import one_line_errors

    max_age_s = None if max_age is None else parse_duration(max_age)
    with one_line_errors("export-metrics"):
        rows = _status_rows(sites, db, max_age_s, stale_level)
        text = _metrics_text(rows)
        from gprwarn.plainfile import write_text_atomically

        write_text_atomically(file, text)


@click.command()
@click.argument("site")
@db_option
@click.option(
    "--csv",
    "as_csv",
    is_flag=True,
    help="Comma-separated values, one row an epoch, the same columns for every site.",
)
@json_option("A JSON list, one object an epoch; every object has every key (null: unknown).")
def history(site: str, db: str | None, as_csv: bool, as_json: bool) -> None:
    """Every epoch of SITE, in time order: its features and its level.

    Exit status 0, or 1 when the site is not in the store or the store cannot
    be read (one line, ``gprwarn history: ...``).
    """
    from gprwarn.cli.errors import one_line_errors

    if as_csv and as_json:
        raise click.UsageError("give at most one of --csv and --json")
    with one_line_errors("history"):
        from gprwarn.site.status import history_rows
        from gprwarn.store import open_store

        with open_store(db, read_only=True) as store:
            rows = history_rows(store, site)
    if not rows:
        click.echo(f"gprwarn history: site {site!r} is not in the store", err=True)
        raise SystemExit(1)
    if as_json:
        click.echo(json.dumps(rows, indent=2, allow_nan=False))
    elif as_csv:
        from gprwarn.site.status import write_history_csv

        write_history_csv(rows, sys.stdout)
    else:
        click.echo(
            f"{'time':<21} {'event':>5} {'level':<8} {'H1 longest':>10} {'drop':>7} "
            f"{'band':>6} {'H1':>3} {'W H1':>6} {'moved':>7} {'conv z':>6} {'frame':>6} "
            f"{'turn':>6}  reason"
        )
        for r in rows:
            event = "" if r["event"] is None else r["event"]
            click.echo(
                f"{r['time']:<21} {event:>5} {r['level']:<8} "
                f"{_fmt(r['h1_longest_length'], '.3f', ''):>10} "
                f"{_fmt(r['relative_drop'], '.2%', ''):>7} "
                f"{_fmt(r['noise_band_high'], '.2%', ''):>6} "
                f"{_fmt(r['h1_count'], 'd', ''):>3} "
                f"{_fmt(r['h1_wasserstein_reference'], '.3f', ''):>6} "
                f"{_fmt(r.get('move_max'), '.3f', ''):>7} "
                f"{_fmt(r.get('move_convergence_z'), '.1f', ''):>6} "
                f"{_fmt(_frame_shift(r), '.3f', ''):>6} "
                f"{_fmt(r.get('reg_rotation_deg'), '.3f', ''):>6}  {_one_line(r['reason'])}"
            )


def _frame_shift(row: dict[str, Any]) -> float | None:
    """How far the registration moved the epoch's survey frame at the opening (m)."""
    shift = [row.get(k) for k in ("reg_shift_x", "reg_shift_y", "reg_shift_z") if k in row]
    known = [float(v) for v in shift if v is not None]
    if not shift or len(known) < len(shift):
        return None
    return sum(v * v for v in known) ** 0.5
