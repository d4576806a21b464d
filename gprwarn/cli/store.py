"""``gprwarn forget``, ``gprwarn site`` and ``gprwarn copy-store``: the sites a store holds."""

from __future__ import annotations

from typing import Any

import click

from gprwarn.cli.errors import one_line_errors
from gprwarn.cli.options import db_option, json_option


@click.command()
@click.argument("sites", nargs=-1, required=True)
@db_option
@click.option("--yes", is_flag=True, help="Do not ask for confirmation (scripts).")
def forget(sites: tuple[str, ...], db: str | None, yes: bool) -> None:
    """Remove sites, their epochs and the record of their files from the store.

    For a site founded on the wrong epoch (its first file had no event 0):
    forget it, then ingest its files again. All the named sites go in one
    transaction, or none when one of them is unknown. Exit status 0, or 1
    (one line, ``gprwarn forget: ...``) when nothing was removed.
    """
    from gprwarn.store import open_store, store_name

    with one_line_errors("forget"):
        path = store_name(db)
        with open_store(db, create=False) as store:
            unknown = [s for s in sites if store.get_site(s) is None]
            if unknown:
                names = ", ".join(repr(s) for s in unknown)
                click.echo(f"gprwarn forget: {path}: no site {names}; nothing removed", err=True)
                raise SystemExit(1)
            if not yes:
                click.confirm(
                    f"Remove {', '.join(sites)} and all their epochs from {path}?", abort=True
                )
            with store.transaction(sites):
                gone = {s: store.delete_site(s) for s in sites}
    for site_id, epochs in gone.items():
        click.echo(f"forgot site {site_id}: {epochs} epochs removed from {path}")


def _site_lines(info: dict[str, Any]) -> list[str]:
    """``gprwarn site``'s text: one ``name: value`` line per setting."""
    band = info["noise_band"]
    if band is None:
        band_text = "none (no position uncertainty in the reference: the site stays UNKNOWN)"
    else:
        band_text = (
            f"drop {band['drop_low']:.3%} to {band['drop_high']:.3%} at sigma "
            f"{band['sigma']:g} m (std {band['drop_std']:.3%}, at most "
            f"{band['count_high']:g} H1 bars, {band['samples']} perturbations)"
        )
    lines = [
        f"site: {info['site_id']}",
        f"reference epoch: {info['reference_epoch']}",
        f"reference longest H1 bar: {info['reference_h1_longest_length']:.3f} m, "
        f"{info['reference_h1_count']} H1 bars",
        f"region: {info['region_blocks']} blocks (region size {info['region_size']})"
        + (
            ", untracked: the nearest the opening in every epoch"
            if info["block_tracking"] == "none"
            else ""
        ),
        f"noise band: {band_text}",
    ]
    lines += [f"{name}: {value}" for name, value in info["warning"].items()]
    return lines


@click.command()
@click.argument("site_id", metavar="SITE")
@db_option
@json_option("One JSON object: the reference, region, noise band and warning settings.")
def site(site_id: str, db: str | None, as_json: bool) -> None:
    """The stored settings of SITE: reference epoch, region, noise band, warning settings.

    A site keeps the settings of the file that founded it (later ingest
    options do not change them; ingest says so). Exit status 0, or 1 when the
    site is not in the store or the store cannot be read.
    """
    with one_line_errors("site"):
        from gprwarn.site.settings import site_settings
        from gprwarn.store import open_store

        with open_store(db, read_only=True) as store:
            info = site_settings(store, site_id)
    if info is None:
        click.echo(f"gprwarn site: site {site_id!r} is not in the store", err=True)
        raise SystemExit(1)
    if as_json:
        import json

        from gprwarn.plainfile import jsonable

        click.echo(json.dumps(jsonable(info), indent=2, allow_nan=False))
    else:
        click.echo("\n".join(_site_lines(info)))


@click.command("copy-store")
@click.argument("source")
@click.argument("target")
@click.option(
    "--replace",
    is_flag=True,
    help="Replace the sites TARGET already holds (their epochs and file records) with "
    "SOURCE's; without it such a TARGET is refused and nothing is copied.",
)
def copy_store(source: str, target: str, replace: bool) -> None:
    """Copy every site, epoch and file record from the store SOURCE into the store TARGET.

    Either may be an SQLite file (PATH, sqlite:///PATH) or a PostgreSQL
    database (postgresql://user@host:port/dbname), in either direction. TARGET
    is created as ingest would (an existing PostgreSQL database gets the
    tables); its other sites are kept. The copy is one transaction on TARGET,
    read back and compared with SOURCE before it commits: whole, or nothing.
    Exit status: 0 copied (the counts read back are printed); 1 refused
    (TARGET holds some of the sites: --replace) or failed, TARGET unchanged;
    2 a store that cannot be reached or named (unknown URL scheme, no psycopg,
    wrong host, port, database, user or password).
    """
    from contextlib import ExitStack

    from gprwarn.exceptions import StoreConfigError
    from gprwarn.store import open_store, store_name
    from gprwarn.store.copy import copy_store as copy

    names = (store_name(source), store_name(target))
    with one_line_errors("copy-store"), ExitStack() as stack:
        try:
            if _same_store(source, target):
                raise StoreConfigError(f"{names[0]}: SOURCE and TARGET are one store")
            src = stack.enter_context(open_store(source, read_only=True))
            dst = stack.enter_context(open_store(target))
        except StoreConfigError as exc:  # what was named cannot be reached: a usage error
            click.echo(f"gprwarn copy-store: {exc}", err=True)
            raise SystemExit(2) from None
        counts = copy(src, dst, replace=replace, target_name=names[1])
    replaced = f" ({counts.replaced} replaced)" if counts.replaced else ""
    click.echo(
        f"copied {counts.sites} sites{replaced}, {counts.epochs} epochs and {counts.files} "
        f"file records from {names[0]} to {names[1]} (counts read back from the target)"
    )


def _same_store(source: str, target: str) -> bool:
    """True when SOURCE and TARGET name one store (one file, or one URL)."""
    import os

    from gprwarn.store import split_db

    (kind_a, a), (kind_b, b) = split_db(source), split_db(target)
    if kind_a != kind_b:
        return False
    if kind_a == "sqlite":
        return os.path.realpath(a) == os.path.realpath(b)
    return bool(a == b)
