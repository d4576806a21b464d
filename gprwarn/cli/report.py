"""``gprwarn report``: the page of a site an engineer reads first."""

from __future__ import annotations

import click

from gprwarn.cli.options import db_option


def _epochs(
    ctx: click.Context, param: click.Parameter, values: tuple[str, ...]
) -> tuple[str, ...]:
    """Refuse an --epoch that is not an ISO time as the usage error it is (exit 2)."""
    from gprwarn.report import epoch_time_ns

    for value in values:
        try:
            epoch_time_ns(value)
        except ValueError as exc:
            raise click.BadParameter(str(exc)) from None
    return values


@click.command()
@click.argument("site")
@db_option
@click.option(
    "-o",
    "--out",
    "out_dir",
    required=True,
    type=click.Path(file_okay=False),
    help="Directory for index.html, its PNG pictures and history.csv (created if missing).",
)
@click.option(
    "--epoch",
    "epochs",
    multiple=True,
    callback=_epochs,
    metavar="TIME",
    help="Draw the barcode of this epoch (ISO time); repeatable. Default: the "
    "reference, the first epoch of each new level, and the latest.",
)
def report(site: str, db: str | None, out_dir: str, epochs: tuple[str, ...]) -> None:
    """A page of SITE for an engineer: DIR/index.html, its pictures and history.csv.

    The page opens on the latest level, its epoch's age, the drop against its
    noise band and why (and the stored forecast's epochs to CRITICAL); then the
    longest H1 bar over time with the forecast and its band, a per-epoch table,
    the H1 count and the barcodes of the reference, the level changes and the
    latest epoch (docs/MONITORING.md, "The report").

    Exit status 0, or 1 (one line, ``gprwarn report: ...``) when the site is
    not in the store, the store cannot be read or the pictures cannot be written.
    """
    from gprwarn.cli.errors import one_line_errors

    with one_line_errors("report"):
        from gprwarn.report import make_report, stored_overlay
        from gprwarn.store import open_store

        with open_store(db, read_only=True) as store:
            overlay = stored_overlay(store, site) if store.get_site(site) else None
            index = make_report(
                store, site, out_dir, epochs=list(epochs) or None, forecast=overlay
            )
    click.echo(f"wrote {index}")
