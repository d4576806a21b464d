"""``gprwarn forget`` and ``gprwarn site``: managing and showing the sites a store holds."""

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
        f"region: {info['region_blocks']} blocks (region size {info['region_size']})",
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
