"""What a site's store says now and over time: the status and history rows, as plain data.

``gprwarn status`` runs from cron every few minutes and ``gprwarn history``
feeds dashboards, so this module reads only the store and the warning core:
standard library only, never numpy (a test checks ``sys.modules``).
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Mapping, Sequence
from typing import Any, Protocol, TextIO

from gprwarn.core import (
    SAME_BLOCKS_DROP_STD,
    SAME_BLOCKS_REFERENCE,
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
from gprwarn.feature_names import DISTANCE_NAMES, EXTRA_NAMES, FEATURE_NAMES
from gprwarn.formatting import iso_time
from gprwarn.plainfile import jsonable
from gprwarn.store import EpochSummary, Store

#: Every key of a :func:`site_status` row, in order: each row has all of them,
#: None where the site's state leaves one unknown (a monitoring tool's schema must
#: not change with the state of the rock).
STATUS_KEYS: tuple[str, ...] = (
    "site_id",
    "level",
    "reason",
    "findings",
    "latest_epoch",
    "event",
    "age_s",
    "usable",
    "h1_longest_length",
    "reference_h1_longest_length",
    "reference_epoch",
    "reference_event",
    "relative_drop",
    "noise_band_low",
    "noise_band_high",
    "critical_drop",
    "h1_count",
    "n_missing",
    "n_region",
    "source",
    "block_tracking",
    "critical_in",
    "forecast",
)

#: The stored per-epoch features, in order: the fourteen of Table 1, the
#: quantities their thresholds come from, the same-blocks reference, and the
#: distances of the epoch's diagrams to the reference's.
FEATURE_KEYS: tuple[str, ...] = (
    *FEATURE_NAMES,
    *EXTRA_NAMES,
    SAME_BLOCKS_REFERENCE,
    SAME_BLOCKS_DROP_STD,
    *DISTANCE_NAMES,
)

#: Features that count things: integers in the rows.
COUNT_KEYS: frozenset[str] = frozenset({"h0_count", "h1_count"})


def _number(value: Any) -> float | None:
    """A finite float, or None (no number: strict JSON and CSV readers have no NaN)."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _count(value: Any) -> int | None:
    number = _number(value)
    return None if number is None else round(number)


def usable(findings: Sequence[Mapping[str, Any]], bounds: tuple[float, float] | None) -> bool:
    """Whether an epoch's drop can be judged: a noise band, and enough blocks detected.

    An epoch the coverage rule found too gappy (UNKNOWN, or a level held through
    it) or one without a noise band is no measurement of the hole: its drop is
    unknown, not the 100 % that a barcode of too few blocks (no H1 bar) gives.
    """
    return bounds is not None and not any(f.get("rule") == "coverage" for f in findings)


def blank_status(site_id: str | None, level: str, reason: str) -> dict[str, Any]:
    """A status row with every key of :data:`STATUS_KEYS`, for a site with nothing stored."""
    row: dict[str, Any] = dict.fromkeys(STATUS_KEYS)
    row.update(site_id=site_id, level=level, reason=reason, findings=[])
    return row


#: The layout of a stored forecast this gprwarn reads (:mod:`gprwarn.site.forecast`).
#: 2: ``measure`` names the hole measure forecast (an untracked site's is the bar's
#: death; version 1 forecast untracked sites on the length scale and judged every
#: predicted epoch OK), so a version-1 forecast is not read.
FORECAST_VERSION = 2
#: The key of a forecast ingest has marked out of date and not yet replaced.
PENDING = "pending"


def current_forecast(summary: EpochSummary) -> dict[str, Any] | None:
    """The forecast an epoch's row holds, when it is a complete one made at that epoch.

    None where there is none, where ingest has marked it pending (the history
    changed and the new one is not stored yet) or where it was made at another
    epoch: never a forecast of a history that is no longer the site's.
    """
    f = summary.forecast
    if not f or PENDING in f or f.get("version") != FORECAST_VERSION:
        return None
    return f if f.get("origin_ns") == summary.time_ns else None


def critical_in_text(forecast: Mapping[str, Any] | None) -> str:
    """The epochs to CRITICAL of a forecast in a few words (``status``'s ``forecast``)."""
    if forecast is None:
        return "no forecast"
    n, low, high = forecast.get("critical_in"), forecast.get("low"), forecast.get("high")
    if n is None:
        reason = str(forecast.get("reason", ""))
        if reason.startswith("too few epochs"):
            return "too few epochs"
        return f"not within {forecast.get('horizon')} epochs"
    if n == 0:
        return "CRITICAL now"
    spread = "" if low is None or high is None or low == high == n else f" ({low}-{high})"
    method = {
        "lssvm": "LS-SVM",
        "inverse_velocity": "inverse velocity",
        "naive": "last trend",
    }.get(str(forecast.get("method")), str(forecast.get("method")))
    return f"CRITICAL in {n} epoch{'s' * (n != 1)}{spread}, {method}"


#: ``WarningSettings.extra`` key of a site founded, as asked, on an epoch without event 0.
FOUNDED_WITHOUT_EVENT_0 = "founded_without_event_0"


class StatusSource(Protocol):
    """What :func:`site_status` reads: a :class:`Store`, or :class:`StatusReads` of one."""

    def get_reference(self, site_id: str) -> tuple[dict[str, Any], dict[str, Any]] | None: ...

    def latest(self, site_ids: Sequence[str] | None = None) -> list[EpochSummary]: ...

    def epoch_event(self, site_id: str, time_ns: int) -> int | None: ...


class StatusReads:
    """What :func:`site_status` reads of many sites, read from the store in three queries.

    Not three per site: on a server store each is a round trip, and status
    runs over every site on every check. Serves :func:`site_status` as the
    store would; anything not read ahead is asked of the store.
    """

    def __init__(self, store: Store, site_ids: Sequence[str]):
        self._store = store
        self._references = store.references(site_ids)
        self._latest = {s.site_id: s for s in store.latest(list(self._references))}
        self._times = {s: int(r["time_ns"]) for s, (r, _) in self._references.items()}
        self._events = store.epoch_events(self._times)

    def get_reference(self, site_id: str) -> tuple[dict[str, Any], dict[str, Any]] | None:
        return self._references.get(site_id)

    def latest(self, site_ids: Sequence[str] | None = None) -> list[EpochSummary]:
        if site_ids is None:
            return self._store.latest()
        return [self._latest[s] for s in site_ids if s in self._latest]

    def epoch_event(self, site_id: str, time_ns: int) -> int | None:
        if self._times.get(site_id) == int(time_ns):
            return self._events[site_id]
        return self._store.epoch_event(site_id, time_ns)


def site_status(
    store: StatusSource,
    site_id: str,
    *,
    max_age_s: float | None = None,
    stale_level: str | None = None,
    now_s: float | None = None,
) -> dict[str, Any]:
    """The status of one site as plain data: level, reason and the numbers behind them.

    Parameters
    ----------
    max_age_s
        The site is stale when its latest epoch is older (default: the site's
        ``stale_after_s`` setting).
    stale_level
        What a stale site reads as, one of :data:`gprwarn.core.STALE_LEVELS`
        (default: the site's ``stale_level`` setting, ``"keep"``).

    Returns
    -------
    dict
        Every key of :data:`STATUS_KEYS`, None where unknown, no NaN.
    """
    site = store.get_reference(site_id)
    if site is None:
        return blank_status(site_id, "UNKNOWN", f"site {site_id!r} is not in the store")
    latest = store.latest([site_id])
    if not latest:
        row = blank_status(site_id, "UNKNOWN", "no epoch stored for this site")
        row["block_tracking"] = Reference.from_dict(site[0]).block_tracking
        return row
    summary = latest[0]
    reference = Reference.from_dict(site[0])
    settings = WarningSettings.from_dict(site[1])
    obs = observe(summary)
    bounds = drop_band(reference, obs)
    level, findings = Level(summary.level), list(summary.findings)
    now_s = time.time() if now_s is None else now_s
    age = now_s - summary.time_ns / 1e9
    limit = max_age_s if max_age_s is not None else settings.stale_after_s
    ok = usable(findings, bounds)
    out = blank_status(site_id, level.name, "")
    out.update(
        latest_epoch=iso_time(summary.time_ns),
        event=summary.event,
        age_s=age,
        usable=ok,
        h1_longest_length=_number(summary.features.get("h1_longest_length")),
        # on this epoch's detected blocks: the length the drop is measured against (an
        # untracked site's drop is of the bar's death: its own reference length here)
        reference_h1_longest_length=_number(
            reference_length(reference, obs) if reference.tracked else reference.h1_longest_length
        ),
        reference_epoch=iso_time(reference.time_ns),
        relative_drop=_number(relative_drop(reference, obs)) if ok else None,
        noise_band_low=None if bounds is None else bounds[0],
        noise_band_high=None if bounds is None else bounds[1],
        critical_drop=None if bounds is None else settings.critical_factor * bounds[1],
        h1_count=_count(summary.features.get("h1_count")),
        n_missing=summary.n_missing,
        n_region=summary.n_region,
        source=summary.source,
        block_tracking=reference.block_tracking,
    )
    if limit is not None:
        rule = StaleRule(limit, stale_level or settings.stale_level)
        stale = rule.evaluate(age, level)
        if stale is not None:
            # A kept level keeps the findings that raised it, after the stale one.
            kept = findings if stale.level == level and level != Level.UNKNOWN else []
            level, findings = stale.level, [stale.to_dict(), *kept]
    out["reference_event"] = store.epoch_event(site_id, reference.time_ns)
    founding = _founding_finding(site_id, reference, settings, out["reference_event"])
    if founding is not None:
        level, findings = worst([level, founding.level]), [*findings, founding.to_dict()]
    reason = reason_of(findings, "longest H1 bar within its noise band")
    out.update(level=level.name, reason=reason, findings=jsonable(findings))
    # The epochs to red, for a site at WARNING (a CRITICAL one is there: 0).
    if level == Level.WARNING:
        forecast = current_forecast(summary)
        out.update(
            critical_in=None if forecast is None else forecast.get("critical_in"),
            forecast=critical_in_text(forecast),
        )
    elif level == Level.CRITICAL:
        out.update(critical_in=0, forecast="CRITICAL now")
    return out


def history_columns(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The keys of :func:`history_rows`: the fixed ones, then any other feature stored."""
    fixed = list(_HISTORY_HEAD) + list(FEATURE_KEYS) + ["source"]
    extra = dict.fromkeys(k for row in rows for k in row if k not in fixed)
    return fixed[:-1] + list(extra) + fixed[-1:]


_HISTORY_HEAD = (
    "time",
    "event",
    "level",
    "reason",
    "usable",
    "relative_drop",
    "noise_band_high",
    "sigma",
    "n_missing",
    "block_tracking",
)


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
    """Every epoch of a site in time order: features, level and why.

    Every row has the same keys (:func:`history_columns`), None where a value
    is unknown or not a number (no NaN), counts as integers; ``relative_drop``
    is None on an epoch that is no measurement of the hole (:func:`usable`).
    """
    site = store.get_reference(site_id)
    if site is None:
        return []
    reference = Reference.from_dict(site[0])
    rows = []
    for summary in store.summaries(site_id):
        obs = observe(summary)
        bounds = drop_band(reference, obs)
        ok = usable(summary.findings, bounds)
        rows.append(
            {
                "time": iso_time(summary.time_ns),
                "event": summary.event,
                "level": Level(summary.level).name,
                "reason": reason_of(summary.findings),
                "usable": ok,
                "relative_drop": _number(relative_drop(reference, obs)) if ok else None,
                "noise_band_high": None if bounds is None else bounds[1],
                "sigma": summary.sigma,
                "n_missing": summary.n_missing,
                "block_tracking": reference.block_tracking,
                **{
                    k: _count(v) if k in COUNT_KEYS else _number(v)
                    for k, v in summary.features.items()
                },
                # The movement channel, with the fitted frame shift and rotation.
                **{k: _number(v) for k, v in summary.movement.items()},
                "source": summary.source,
            }
        )
    columns = history_columns(rows)
    return [{k: row.get(k) for k in columns} for row in rows]


def write_history_csv(rows: Sequence[Mapping[str, Any]], stream: TextIO) -> None:
    """:func:`history_rows` as CSV, a header and one line per epoch, empty where unknown.

    Every row has every column, so a reader's schema holds whatever the state
    of the site (``gprwarn history --csv`` and the report's ``history.csv``).
    """
    writer = csv.DictWriter(stream, fieldnames=history_columns(rows), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
