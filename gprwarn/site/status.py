"""What a site's store says now and over time: the status and history rows, as plain data.

``gprwarn status`` runs from cron every few minutes and ``gprwarn history``
feeds dashboards, so this module reads only the store and the warning core:
standard library only, never numpy (a test checks ``sys.modules``).
"""

from __future__ import annotations

import time
from typing import Any

from gprwarn.core import (
    Level,
    Reference,
    StaleRule,
    WarningSettings,
    drop_band,
    observe,
    reason_of,
    reference_length,
    relative_drop,
)
from gprwarn.formatting import iso_time
from gprwarn.store import Store


def site_status(
    store: Store, site_id: str, *, max_age_s: float | None = None, now_s: float | None = None
) -> dict[str, Any]:
    """The status of one site as plain data: level, reason and the numbers behind them."""
    site = store.get_reference(site_id)
    out: dict[str, Any] = {"site_id": site_id}
    if site is None:
        out.update(level="UNKNOWN", reason=f"site {site_id!r} is not in the store", findings=[])
        return out
    latest = store.latest([site_id])
    if not latest:
        out.update(level="UNKNOWN", reason="no epoch stored for this site", findings=[])
        return out
    summary = latest[0]
    reference = Reference.from_dict(site[0])
    settings = WarningSettings.from_dict(site[1])
    obs = observe(summary)
    bounds = drop_band(reference, obs)
    level, findings = Level(summary.level), list(summary.findings)
    now_s = time.time() if now_s is None else now_s
    age = now_s - summary.time_ns / 1e9
    limit = max_age_s if max_age_s is not None else settings.stale_after_s
    out.update(
        latest_epoch=iso_time(summary.time_ns),
        event=summary.event,
        age_s=age,
        h1_longest_length=summary.features.get("h1_longest_length"),
        # on this epoch's detected blocks: the length the drop is measured against
        reference_h1_longest_length=reference_length(reference, obs),
        reference_epoch=iso_time(reference.time_ns),
        relative_drop=relative_drop(reference, obs),
        noise_band_low=None if bounds is None else bounds[0],
        noise_band_high=None if bounds is None else bounds[1],
        critical_drop=None if bounds is None else settings.critical_factor * bounds[1],
        h1_count=summary.features.get("h1_count"),
        n_missing=summary.n_missing,
        n_region=summary.n_region,
        source=summary.source,
    )
    stale = None if limit is None else StaleRule(limit).evaluate(age, level)
    if stale is not None:
        level, findings = stale.level, [stale.to_dict()]
    reason = reason_of(findings, "longest H1 bar within its noise band")
    out.update(level=level.name, reason=reason, findings=findings)
    return out


def history_rows(store: Store, site_id: str) -> list[dict[str, Any]]:
    """Every epoch of a site in time order: features, level and why."""
    site = store.get_reference(site_id)
    if site is None:
        return []
    reference = Reference.from_dict(site[0])
    rows = []
    for summary in store.summaries(site_id):
        obs = observe(summary)
        bounds = drop_band(reference, obs)
        rows.append(
            {
                "time": iso_time(summary.time_ns),
                "event": summary.event,
                "level": Level(summary.level).name,
                "reason": reason_of(summary.findings),
                "relative_drop": relative_drop(reference, obs),
                "noise_band_high": None if bounds is None else bounds[1],
                "sigma": summary.sigma,
                "n_missing": summary.n_missing,
                **summary.features,
                "source": summary.source,
            }
        )
    return rows
