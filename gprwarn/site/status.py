"""What a site's store says now and over time: the status and history rows, as plain data.

``gprwarn status`` runs from cron every few minutes and ``gprwarn history``
feeds dashboards, so this module reads only the store and the warning core:
standard library only, never numpy (a test checks ``sys.modules``).
"""

from __future__ import annotations

import time
from typing import Any

from gprwarn.core import (
    Finding,
    Level,
    Reference,
    StaleRule,
    WarningSettings,
    drop_band,
    observe,
    reason_of,
    reference_length,
    relative_drop,
    worst,
)
from gprwarn.formatting import iso_time
from gprwarn.store import Store

#: ``WarningSettings.extra`` key of a site founded, as asked, on an epoch without event 0.
FOUNDED_WITHOUT_EVENT_0 = "founded_without_event_0"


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
    out["reference_event"] = store.epoch_event(site_id, reference.time_ns)
    founding = _founding_finding(site_id, reference, settings, out["reference_event"])
    if founding is not None:
        level, findings = worst([level, founding.level]), [*findings, founding.to_dict()]
    reason = reason_of(findings, "longest H1 bar within its noise band")
    out.update(level=level.name, reason=reason, findings=findings)
    return out


def _founding_finding(
    site_id: str, reference: Reference, settings: WarningSettings, event: int | None
) -> Finding | None:
    """A finding when the site's reference epoch is not its event 0 (None when it is).

    Such a site measures every level from a later state than the natural one
    (stores from before ingest refused to found a site without event 0 hold
    some). UNKNOWN then, since an OK from the wrong state means nothing; only
    a note when the site was founded so on purpose (``--found-without-event-0``).
    """
    if event is None or event == 0:
        return None
    when = iso_time(reference.time_ns)
    if settings.extra.get(FOUNDED_WITHOUT_EVENT_0):
        reason = f"founded on epoch {when} (event {event}), as asked: the survey has no event 0"
        return Finding("reference", Level.OK, reason, float(event), 0.0)
    reason = (
        f"founded on epoch {when} (event {event}), not on event 0: levels are measured "
        f"from a later state; run 'gprwarn forget {site_id}' and ingest its files again"
    )
    return Finding("reference", Level.UNKNOWN, reason, float(event), 0.0)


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
