"""One error format for the commands: ``gprwarn CMD: message``, one line, never a traceback.

A person on call reads the line in a cron mail or a monitoring console; a
traceback there says nothing they can act on. Deliberate errors
(:mod:`gprwarn.exceptions`), files that cannot be read or written and stores
SQLite cannot use say what they are; anything else is called an internal
error, still in one line, with its type so it can be reported.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from contextlib import contextmanager

import click


def describe(exc: BaseException) -> str:
    """What went wrong, in one line, for a person."""
    from gprwarn.exceptions import (
        PicksError,
        PlainFileError,
        ReportError,
        StoreError,
        SurveyError,
    )

    if isinstance(exc, StoreError | ReportError | PlainFileError | SurveyError | PicksError):
        text = str(exc)
    elif isinstance(exc, OSError):
        where = f"{exc.filename}: " if exc.filename is not None else ""
        text = f"{where}{exc.strerror or exc}"
    elif isinstance(exc, sqlite3.Error):
        text = f"the store cannot be used: {exc}"
    else:
        text = f"internal error ({type(exc).__name__}: {exc}); please report it"
    return " ".join(text.split())  # one line, whatever the message held


@contextmanager
def one_line_errors(command: str, code: int = 1) -> Iterator[None]:
    """Turn any error in the block into ``gprwarn COMMAND: message`` on stderr and ``code``.

    Click's own exceptions (usage errors, aborts, exits) pass through: click
    prints and exits for them.
    """
    try:
        yield
    except (click.ClickException, click.exceptions.Exit, click.Abort):
        raise
    except Exception as exc:
        click.echo(f"gprwarn {command}: {describe(exc)}", err=True)
        raise SystemExit(code) from None
