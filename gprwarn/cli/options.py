"""Options several commands share, declared once (as sqlite-utils does)."""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any, TypeVar

import click

from gprwarn.core.state import STALE_LEVELS

F = TypeVar("F", bound=Callable[..., Any])

_DB_HELP = (
    "The store: an SQLite file (PATH, sqlite:///PATH) or a PostgreSQL database "
    "(postgresql://user@host:port/dbname, password from PGPASSWORD or ~/.pgpass). "
    "Default: $GPRWARN_DB, else "
    "$XDG_DATA_HOME/gprwarn/gprwarn.sqlite (~/.local/share/gprwarn/gprwarn.sqlite)."
)
_DURATION = re.compile(r"^\s*(\d+(?:\.\d*)?)\s*([smhdw]?)\s*$")
_SECONDS = {"": 1, "s": 1, "m": 60, "h": 3600, "d": 86400, "w": 604800}


def db_option(command: F) -> F:
    """``--db STORE``: the store, a path or a URL (a plain ``click.Path`` accepts both)."""
    return click.option("--db", type=click.Path(dir_okay=False), default=None, help=_DB_HELP)(
        command
    )


def json_option(help: str) -> Callable[[F], F]:
    """``--json`` (the ``as_json`` parameter), with what the command's JSON holds."""
    return click.option("--json", "as_json", is_flag=True, help=help)


def jobs_option(help: str = "Worker processes.") -> Callable[[F], F]:
    """``-j/--jobs N``: worker processes, at least 1."""
    return click.option(
        "-j",
        "--jobs",
        type=click.IntRange(min=1),
        default=1,
        show_default=True,
        help=help,
    )


def scheduler_option(command: F) -> F:
    """``--scheduler ADDRESS|local``: do the command's many tasks on dask.distributed."""
    return click.option(
        "--scheduler",
        default=None,
        metavar="ADDRESS|local",
        help="Score on dask.distributed, one task per site: 'local' (a LocalCluster of "
        "--jobs workers) or a running scheduler's address, tcp://host:8786 (its workers; "
        "--jobs is not used); needs pip install 'gprwarn[distributed]' (docs/CLUSTER.md).",
    )(command)


def parse_duration(text: str) -> float:
    """Seconds in ``"90"``, ``"90s"``, ``"15m"``, ``"36h"``, ``"2d"`` or ``"1w"``."""
    match = _DURATION.match(text)
    if not match:
        raise click.BadParameter(f"{text!r} is not a duration such as 90s, 15m, 36h, 2d or 1w")
    return float(match.group(1)) * _SECONDS[match.group(2)]


def stale_options(command: F) -> F:
    """``--max-age DURATION`` and ``--stale-level keep|unknown``: when a site is stale, and
    what it then reads as (``max_age`` a text for :func:`parse_duration`)."""
    command = click.option(
        "--stale-level",
        type=click.Choice(STALE_LEVELS),
        default=None,
        help="What a stale site reads as: 'keep' the worse of its last level and UNKNOWN (a "
        "CRITICAL site stays CRITICAL), or 'unknown'. Default: the site's setting, 'keep'.",
    )(command)
    return click.option(
        "--max-age",
        default=None,
        metavar="DURATION",
        help="Stale when the latest survey is older (90s, 15m, 36h, 2d, 1w): UNKNOWN, or the "
        "last level kept (see --stale-level).",
    )(command)
