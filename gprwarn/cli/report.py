"""``gprwarn report``: pictures of a site for an engineer."""

from __future__ import annotations

import sqlite3

import click

from gprwarn.cli.options import db_option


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
    from gprwarn.exceptions import ReportError, StoreError
    from gprwarn.report import make_report
    from gprwarn.store import open_store, resolve_db_path

    try:
        with open_store(db, read_only=True) as store:
            index = make_report(store, site, out_dir, epochs=list(epochs) or None)
    except (ReportError, StoreError) as exc:
        click.echo(f"gprwarn report: {exc}", err=True)
        raise SystemExit(1) from None
    except sqlite3.Error as exc:
        click.echo(f"gprwarn report: {resolve_db_path(db)}: {exc}", err=True)
        raise SystemExit(1) from None
    click.echo(f"wrote {index}")
