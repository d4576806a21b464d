"""The status rows as Prometheus metrics: the text node_exporter's textfile collector reads.

``gprwarn status --openmetrics`` and ``gprwarn export-metrics`` print what
:func:`metrics_text` makes of :func:`gprwarn.site.status.site_status` rows. It
is the Prometheus text exposition format 0.0.4, the one node_exporter's
textfile collector parses, written so that it is valid OpenMetrics 1.0 text as
well: gauges only, no timestamps, and a final ``# EOF`` line (OpenMetrics
requires it; a 0.0.4 reader, node_exporter's included, reads it as a comment).

Standard library only, like the status rows it formats (``status`` runs from
cron; ``tests/test_architecture.py`` checks it loads no numpy). No Prometheus
client library at run time: the format is a few lines of text, and the tests
check it with ``prometheus_client``'s own parsers and a real node_exporter.

The metrics, their units and which value has no sample when are listed in
docs/MONITORING.md (section "Prometheus"); :data:`GAUGES` is that list.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from gprwarn.core import Level
from gprwarn.formatting import iso_time_ns

#: The one prefix of every metric name.
PREFIX = "gprwarn_"

#: The status key of the forecast's expected epochs until CRITICAL (issue #15): a
#: number, or None/absent while no forecast exists; exported as
#: ``gprwarn_critical_in_epochs``, no sample when there is no number.
CRITICAL_IN = "critical_in"

Row = Mapping[str, Any]


@dataclass(frozen=True)
class Gauge:
    """One metric family: its name (without :data:`PREFIX`), help text and value of a row.

    ``value`` gives None where the row has no number: the site then has no
    sample of this metric (never NaN, see :func:`metrics_text`).
    """

    name: str
    help: str
    value: Callable[[Row], float | None]


def _key(key: str) -> Callable[[Row], float | None]:
    return lambda row: row.get(key)


def _judged(key: str) -> Callable[[Row], float | None]:
    """A value measured on the latest epoch's barcode: none when the epoch is not usable.

    A barcode of too few detected blocks has no tunnel hole to measure; its
    "longest H1 bar" and bar count are no measurement, as the perfdata's ``U``
    says for the same values.
    """
    return lambda row: row.get(key) if row.get("usable") else None


def _level(row: Row) -> float:
    return int(Level[row["level"]])


def _usable(row: Row) -> float | None:
    return None if row.get("usable") is None else int(bool(row["usable"]))


def _latest_epoch_s(row: Row) -> float | None:
    latest = row.get("latest_epoch")
    return None if latest is None else iso_time_ns(latest) / 1e9


#: Every per-site metric, in the order written. Names carry base units (metres,
#: seconds, ratios: 0.05 is 5 %), as Prometheus's naming conventions ask.
GAUGES: tuple[Gauge, ...] = (
    Gauge(
        "level",
        "Warning level of the site: 0 OK, 1 WARNING, 2 CRITICAL, 3 UNKNOWN (the exit codes "
        "of gprwarn status; 3 is not worse than 2, compare with ==).",
        _level,
    ),
    Gauge(
        "usable",
        "1 when the latest epoch's drop can be judged, 0 when not (too many blocks "
        "undetected, or no noise band).",
        _usable,
    ),
    Gauge(
        "h1_longest_length_metres",
        "Length of the longest H1 bar (the tunnel's hole) at the latest epoch.",
        _judged("h1_longest_length"),
    ),
    Gauge(
        "reference_h1_longest_length_metres",
        "Length of the longest H1 bar at the reference epoch, on the latest epoch's "
        "detected blocks: what the drop is measured against.",
        _key("reference_h1_longest_length"),
    ),
    Gauge(
        "h1_drop_ratio",
        "Relative drop of the longest H1 bar from the reference (0.05 is 5 %).",
        _key("relative_drop"),
    ),
    Gauge(
        "noise_band_low_ratio",
        "Low edge of the drop's noise band, as a ratio.",
        _key("noise_band_low"),
    ),
    Gauge(
        "noise_band_high_ratio",
        "High edge of the drop's noise band, as a ratio: a drop above it is WARNING.",
        _key("noise_band_high"),
    ),
    Gauge(
        "critical_drop_ratio",
        "Drop at which the site is CRITICAL, as a ratio.",
        _key("critical_drop"),
    ),
    Gauge(
        "h1_bars",
        "Number of H1 bars (holes) at the latest epoch.",
        _judged("h1_count"),
    ),
    Gauge(
        "undetected_blocks",
        "Region blocks the latest survey did not detect.",
        _key("n_missing"),
    ),
    Gauge(
        "region_blocks",
        "Blocks in the site's region around the opening.",
        _key("n_region"),
    ),
    Gauge(
        "latest_epoch_timestamp_seconds",
        "Time of the latest epoch (survey), Unix time.",
        _latest_epoch_s,
    ),
    Gauge(
        "critical_in_epochs",
        "Expected epochs until CRITICAL, from the forecast; no sample without a forecast.",
        _key(CRITICAL_IN),
    ),
)


def escape_label_value(value: str) -> str:
    """``value`` as the inside of a quoted label value: ``\\``, ``"`` and line feed escaped.

    The three escapes both formats define; any other character (UTF-8)
    stands for itself.
    """
    return value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")


def _escape_help(text: str) -> str:
    return text.replace("\\", "\\\\").replace("\n", "\\n")


def format_value(value: float) -> str:
    """A sample value: an integer as such, a float to its shortest exact text."""
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, int):
        return str(value)
    value = float(value)
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "+Inf" if value > 0 else "-Inf"
    return repr(value)


def metrics_text(rows: Iterable[Row], version: str) -> str:
    """The exposition of ``rows`` (status rows, one per site): HELP, TYPE, samples, ``# EOF``.

    Every family has its HELP and TYPE lines whether or not a site has a
    sample, so the file's schema does not change with the state of the rock.
    A value the row leaves unknown (None, or absent as ``critical_in`` is
    before forecasts) is no sample rather than NaN: NaN would be the one
    value every alert comparison silently reads as false and every sum or
    ratio over sites carries on; a missing sample is what ``absent()`` and
    ``unless`` see, and ``gprwarn_usable`` says why. A row without a site id
    (the placeholder of a store that cannot be read) is skipped; a site
    named twice is written once (a sample must not repeat).
    """
    by_site: dict[str, Row] = {}
    for row in rows:
        if row.get("site_id") is not None:
            by_site.setdefault(str(row["site_id"]), row)
    lines = [
        f"# HELP {PREFIX}info The gprwarn that wrote these metrics; the value is always 1.",
        f"# TYPE {PREFIX}info gauge",
        f'{PREFIX}info{{version="{escape_label_value(version)}"}} 1',
    ]
    for gauge in GAUGES:
        name = PREFIX + gauge.name
        lines += [f"# HELP {name} {_escape_help(gauge.help)}", f"# TYPE {name} gauge"]
        for site in sorted(by_site):
            value = gauge.value(by_site[site])
            if value is not None:
                label = escape_label_value(site)
                lines.append(f'{name}{{site="{label}"}} {format_value(value)}')
    lines.append("# EOF")
    return "\n".join(lines) + "\n"
