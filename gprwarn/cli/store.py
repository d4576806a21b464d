"""``gprwarn forget``: managing the sites a store holds."""

from __future__ import annotations

import sqlite3
from typing import NoReturn

import click

from gprwarn.cli.options import db_option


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
        # create=False: a mistyped --db is "no such store", not an empty one.
        with open_store(db, create=False) as store:
            unknown = [s for s in sites if store.get_site(s) is None]
            if unknown:
                names = ", ".join(repr(s) for s in unknown)
                _fail(f"{path}: no site {names}; nothing removed")
            if not yes:
                click.confirm(
                    f"Remove {', '.join(sites)} and all their epochs from {path}?", abort=True
                )
            with store.transaction():
                gone = {s: store.delete_site(s) for s in sites}
    except StoreError as exc:
        _fail(str(exc))
    except sqlite3.Error as exc:
        _fail(f"{path}: {exc}")
    for site_id, epochs in gone.items():
        click.echo(f"forgot site {site_id}: {epochs} epochs removed from {path}")


def _fail(message: str) -> NoReturn:
    """One line in the format of every command's errors, exit status 1."""
    click.echo(f"gprwarn forget: {message}", err=True)
    raise SystemExit(1)
