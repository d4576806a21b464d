"""A site's stored settings: what ``gprwarn site`` shows, and what ingest did not apply.

A site's reference, region and warning settings are chosen once, by the file
that founds it; an existing site keeps its own whatever options a later
``gprwarn ingest`` is given. This module shows those settings and names the
options that were given but not applied, so neither goes unsaid.

Standard library only, like :mod:`gprwarn.site.status`: it reads the store's
site row and nothing else.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from typing import Any

from gprwarn.core import Reference, WarningSettings
from gprwarn.formatting import iso_time
from gprwarn.store import Store, open_store

#: The per-site settings ``gprwarn ingest`` takes options for (option ``--region-size``
#: for ``region_size``, and so on); ``model`` is ``WarningSettings.extra["model"]``.
INGEST_SETTINGS: tuple[str, ...] = (
    "region_size",
    "band_z",
    "critical_factor",
    "count_margin",
    "model",
)


def _model(settings: WarningSettings) -> str:
    """The stored learned-model choice; no choice stored is the rules alone."""
    return str(settings.extra.get("model", "none"))


def site_settings(store: Store, site_id: str) -> dict[str, Any] | None:
    """What a site was founded on and is warned by, as plain data; None for an unknown site.

    Returns
    -------
    dict
        ``site_id``; ``reference_epoch`` (ISO time), the reference's longest
        H1 bar and H1 count, its ``sigma``; ``block_tracking`` (``"none"``: the
        region chosen again in every epoch); ``region_blocks`` (blocks in the
        region) and ``region_size`` (asked for); ``noise_band`` (None when the
        reference had no position uncertainty): the drop band at the
        reference's sigma, its standard deviation and the most H1 bars noise
        gives; ``warning``: every warning setting, ``model`` included.
    """
    row = store.get_reference(site_id)
    if row is None:
        return None
    reference = Reference.from_dict(row[0])
    settings = WarningSettings.from_dict(row[1])
    band = reference.band
    warning = {k: v for k, v in settings.to_dict().items() if k != "extra"}
    warning.pop("region_size")
    warning["model"] = _model(settings)
    return {
        "site_id": site_id,
        "reference_epoch": iso_time(reference.time_ns),
        "reference_h1_longest_length": reference.h1_longest_length,
        "reference_h1_count": round(reference.h1_count),
        "sigma": reference.sigma,
        "region_blocks": reference.n_region,
        "block_tracking": reference.block_tracking,
        "region_size": settings.region_size,
        "noise_band": None
        if band is None
        else {
            "sigma": band.sigma,
            "drop_low": band.drop_low,
            "drop_high": band.drop_high,
            "drop_std": band.drop_std,
            "count_high": band.count_high,
            "samples": band.samples,
        },
        "warning": warning,
    }


def settings_not_applied(
    store: Store, site_id: str, given: Mapping[str, Any]
) -> dict[str, tuple[Any, Any]]:
    """The ``given`` settings an existing site does not take: name -> (given, stored).

    ``given`` maps names of :data:`INGEST_SETTINGS` to the values asked for.
    A site not in the store takes them all (nothing is returned); a site
    founded with the same values loses nothing either.
    """
    row = store.get_reference(site_id)
    if row is None:
        return {}
    settings = WarningSettings.from_dict(row[1])
    stored = {name: getattr(settings, name, None) for name in INGEST_SETTINGS}
    stored["model"] = _model(settings)
    wanted = dict(given)
    if given.get("model") is not None:
        from gprwarn.learn.rule import model_for  # only when a model was asked for

        # What a site of this tracking founded with the given model would store
        # ("default" is the untracked default for an untracked site).
        tracking = Reference.from_dict(row[0]).block_tracking
        wanted["model"] = model_for(given["model"], tracking)
    return {
        name: (value, stored[name])
        for name, value in given.items()
        if name in stored and wanted[name] != stored[name]
    }


def not_applied_line(site_id: str, differences: Mapping[str, tuple[Any, Any]]) -> str:
    """One line saying which given settings site ``site_id`` kept its own values of."""
    parts = ", ".join(
        f"--{name.replace('_', '-')} {given} (the site's: {stored})"
        for name, (given, stored) in differences.items()
    )
    return (
        f"site {site_id!r} exists and keeps its own settings; not applied: {parts} "
        f"(gprwarn site {site_id} shows them)"
    )


def not_applied_lines(
    db: str | os.PathLike[str] | None, site_ids: Iterable[str], given: Mapping[str, Any]
) -> list[str]:
    """:func:`not_applied_line` for each of ``site_ids`` in the store at ``db`` that kept
    some of the ``given`` settings, sorted by site (none when nothing was given)."""
    wanted = sorted(set(site_ids))
    if not given or not wanted:
        return []  # nor open the store: one the batch could not open fails here too
    lines = []
    with open_store(db, create=False) as store:
        for site_id in wanted:
            if differences := settings_not_applied(store, site_id, given):
                lines.append(not_applied_line(site_id, differences))
    return lines
