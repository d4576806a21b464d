"""``gprwarn report``: a page an engineer reads first, from the store alone.

For one site (no survey file is needed), into one directory:

- ``index.html``: the latest level in its colour, the latest epoch's time and
  age, the drop against its noise band, why (one finding a line), a forecast
  line when one is given; then the longest-H1 chart, a per-epoch table with a
  link to ``history.csv``, the H1 count and the chosen barcodes; the time it
  was generated and gprwarn's version in the footer;
- ``longest_h1.png``: the longest H1 bar against epoch, with the noise band
  around the reference, the CRITICAL line and the level changes;
- ``h1_count.png``: the number of H1 bars against epoch;
- ``barcode_<time>.png`` for the reference, each level change and the latest
  epoch (:func:`choose_epochs`): H0 bars above H1 bars, the tracked bar in red;
- ``history.csv``: every epoch, as ``gprwarn history SITE --csv`` prints it.

The page is plain HTML with inline CSS (no script); every string that comes
from the store (site ids, reasons, sources) is escaped.

Forecasts
---------
:func:`make_report` takes an optional :class:`ForecastOverlay`: the future
epochs of a forecast of the longest H1 bar, its predicted values and band,
and one line for the page's summary. :func:`plot_longest_h1` draws it in one
place (:func:`_draw_forecast`). ``gprwarn report`` passes none today.

matplotlib runs on the Agg backend (no display needed, safe under cron).
"""

from __future__ import annotations

import html
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from gprwarn import __version__
from gprwarn.core import (
    Level,
    Reference,
    WarningSettings,
    drop_band,
    hole_measure,
    observe,
    reference_length,
)
from gprwarn.exceptions import ReportError
from gprwarn.formatting import iso_time
from gprwarn.plotting import own_style, pyplot
from gprwarn.site.status import history_rows, site_status, usable, write_history_csv
from gprwarn.store import EpochRecord, Store

LEVEL_COLORS = {
    Level.OK: "#2e7d32",
    Level.WARNING: "#f9a825",
    Level.CRITICAL: "#c62828",
    Level.UNKNOWN: "#757575",
}
#: Text on a level's colour: dark on amber, white on the others (contrast).
LEVEL_TEXT_COLORS = {
    Level.OK: "#ffffff",
    Level.WARNING: "#212121",
    Level.CRITICAL: "#ffffff",
    Level.UNKNOWN: "#ffffff",
}
#: The shade of an epoch the rules cannot judge (a gap in the lines).
UNUSABLE_COLOR = "#bdbdbd"
#: The colour of the measured line (the longest H1 bar, the H1 count).
MEASURED_COLOR = "black"
#: The colour of a forecast and its band.
FORECAST_COLOR = "#6a1b9a"
#: Headroom above the data for the level-change labels, as a share of the data's range.
_LABEL_HEADROOM = 0.32


@dataclass(frozen=True)
class ForecastOverlay:
    """A forecast of the longest H1 bar to show on the report.

    Attributes
    ----------
    times_ns
        The future epochs (ns since 1970, UTC), after the latest stored one.
    value
        The predicted longest H1 bar at each of them (m).
    low, high
        Its prediction band (m), same length.
    summary
        One line for the page's summary, e.g. when the site is expected to
        reach CRITICAL and by which method.
    """

    times_ns: Sequence[int]
    value: Sequence[float]
    low: Sequence[float]
    high: Sequence[float]
    summary: str

    def __post_init__(self) -> None:
        n = len(self.times_ns)
        if not n or not len(self.value) == len(self.low) == len(self.high) == n:
            raise ReportError(
                "forecast: times_ns, value, low and high must have the same length, >= 1"
            )


def _time(record: EpochRecord) -> np.datetime64:
    return np.datetime64(int(record.time_ns), "ns")


def _stamp(record: EpochRecord) -> str:
    return np.datetime_as_string(_time(record), unit="s").replace(":", "")


def _days(times_ns: Sequence[int] | npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
    """Instants as matplotlib's date numbers (days), the charts' x coordinates."""
    from matplotlib import dates

    stamps = np.asarray(times_ns, dtype=np.int64).astype("datetime64[ns]")
    return np.asarray(dates.date2num(stamps), dtype=np.float64)


def choose_epochs(records: Sequence[EpochRecord], reference_ns: int, limit: int = 6) -> list[int]:
    """Indices of the epochs worth a barcode: the reference, each level change, the latest."""
    chosen = [i for i, r in enumerate(records) if r.time_ns == reference_ns][:1]
    for i in range(1, len(records)):
        if records[i].level != records[i - 1].level:
            chosen.append(i)
    if records:
        chosen.append(len(records) - 1)
    unique = sorted(set(chosen))
    if len(unique) > limit:
        # Keep the reference and the latest; thin the level changes in between.
        inner = unique[1:-1]
        keep = np.linspace(0, len(inner) - 1, limit - 2).round().astype(int)
        unique = [unique[0], *(inner[k] for k in sorted(set(keep))), unique[-1]]
    return unique


@own_style
def plot_barcode(
    diagrams: Sequence[npt.NDArray[np.float64]], title: str, path: Path, scale: float | None = None
) -> Path:
    """One barcode picture: H0 above H1, bars sorted by birth then length.

    The longest H1 bar, the one the warning tracks, is red and named in the
    legend. Infinite bars are drawn to the right edge with an arrow head.
    """
    plt = pyplot()
    from matplotlib.lines import Line2D

    finite = [d[np.isfinite(d[:, 1]), 1] for d in diagrams if len(d)]
    top = scale or max((float(f.max()) for f in finite if f.size), default=1.0) * 1.08
    # Square-root heights: a panel of a few H1 bars stays readable beside 42 H0 bars.
    heights = [max(len(d), 1) ** 0.5 for d in diagrams[:2]]
    fig, axes = plt.subplots(
        2,
        1,
        figsize=(4.2, 3.3),
        sharex=True,
        gridspec_kw={"height_ratios": heights},
        layout="constrained",
    )
    colors = {"h0": "#1565c0", "h1": "#78909c", "tracked": LEVEL_COLORS[Level.CRITICAL]}
    for dim, (ax, diagram) in enumerate(zip(axes, diagrams[:2], strict=True)):
        diagram = np.asarray(diagram, dtype=np.float64).reshape(-1, 2)
        order = np.lexsort((-(diagram[:, 1] - diagram[:, 0]), diagram[:, 0]))
        diagram = diagram[order]
        lengths = diagram[:, 1] - diagram[:, 0]
        longest = (
            int(np.argmax(np.where(np.isfinite(lengths), lengths, -1))) if len(lengths) else -1
        )
        for row, (birth, death) in enumerate(diagram):
            end = death if np.isfinite(death) else top
            kind = "h0" if dim == 0 else ("tracked" if row == longest else "h1")
            width = 2.4 if kind == "tracked" else 1.4
            ax.plot([birth, end], [row, row], color=colors[kind], linewidth=width)
            if not np.isfinite(death):
                ax.plot(end, row, marker=">", color=colors[kind], markersize=4)
        ax.set_ylim(-1, max(len(diagram), 1))
        ax.set_yticks([])
        ax.set_ylabel(f"H{dim} ({len(diagram)})", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(axis="x", alpha=0.3)
    axes[-1].set_xlim(0, top)
    axes[-1].set_xlabel("edge length ε (m)", fontsize=8)
    axes[0].set_title(title, fontsize=8)
    legend = [
        Line2D([], [], color=colors["h0"], label="H0: blocks joined at ε"),
        Line2D([], [], color=colors["h1"], label="H1: other holes"),
        Line2D(
            [],
            [],
            color=colors["tracked"],
            linewidth=2.4,
            label="longest H1 bar: the tunnel's\nhole, tracked by the warning",
        ),
        Line2D([], [], color="#424242", marker=">", linestyle="", label="alive at the largest ε"),
    ]
    axes[0].legend(handles=legend, loc="upper right", fontsize=6.5, framealpha=0.9)
    return _save(fig, path)


def _edges(x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Cell edges around each epoch: halfway to its neighbours, half a day for a lone one."""
    if len(x) == 1:
        return np.array([x[0] - 0.5, x[0] + 0.5])
    middle = (x[1:] + x[:-1]) / 2
    return np.concatenate([[2 * x[0] - middle[0]], middle, [2 * x[-1] - middle[-1]]])


def _steps(
    edges: npt.NDArray[np.float64], values: npt.NDArray[np.float64]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """A per-epoch value as a flat step over its cell; a NaN cell is a gap."""
    return np.repeat(edges, 2)[1:-1], np.repeat(values, 2)


def _time_axis(ax: Any, edges: npt.NDArray[np.float64]) -> None:
    """Dates readable at any span, and a one-epoch site's axis a day either side of it."""
    from matplotlib import dates

    locator = dates.AutoDateLocator(minticks=3, maxticks=9)
    ax.xaxis.set_major_locator(locator)
    ax.xaxis.set_major_formatter(dates.ConciseDateFormatter(locator))
    span = edges[-1] - edges[0]
    pad = 0.5 if len(edges) == 2 else 0.02 * span
    ax.set_xlim(edges[0] - pad, edges[-1] + pad)
    ax.set_xlabel("survey epoch (UTC)")


def _shade_unusable(ax: Any, edges: npt.NDArray[np.float64], judged: Sequence[bool]) -> None:
    """Grey cells where the rules cannot judge an epoch, labelled once in the legend."""
    label = "not judged (too few blocks detected, or no band)"
    for i, ok in enumerate(judged):
        if not ok:
            ax.axvspan(edges[i], edges[i + 1], color=UNUSABLE_COLOR, alpha=0.45, lw=0, label=label)
            label = "_nolegend_"


def _mark_levels(
    ax: Any,
    x: npt.NDArray[np.float64],
    values: npt.NDArray[np.float64],
    records: Sequence[EpochRecord],
    size: float,
) -> None:
    """One dot per epoch in the colour of its level, each level once in the legend."""
    for level in Level:
        mask = np.array([r.level == level for r in records]) & np.isfinite(values)
        if mask.any():
            ax.scatter(
                x[mask],
                values[mask],
                color=LEVEL_COLORS[level],
                zorder=3,
                s=size,
                label=level.name,
            )


def _label_level_changes(
    ax: Any, x: npt.NDArray[np.float64], records: Sequence[EpochRecord]
) -> None:
    """A line at each level change, labelled inside the axes near their top."""
    for i in range(1, len(records)):
        if records[i].level != records[i - 1].level:
            level = Level(records[i].level)
            ax.axvline(x[i], color=LEVEL_COLORS[level], linewidth=1, alpha=0.8, zorder=1)
            ax.text(
                x[i],
                0.97,
                f"→ {level.name}",
                transform=ax.get_xaxis_transform(),  # x in data, y in axes fraction
                rotation=90,
                va="top",
                ha="right",
                fontsize=7.5,
                color=LEVEL_COLORS[level],
                bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.85, "pad": 1},
                zorder=4,
                clip_on=True,
            )


def _headroom(ax: Any, *arrays: npt.ArrayLike) -> None:
    """Y limits around every finite value, with room above for the level-change labels."""
    values = np.concatenate([np.ravel(np.asarray(a, dtype=np.float64)) for a in arrays])
    values = values[np.isfinite(values)]
    if not values.size:
        return
    low, high = float(values.min()), float(values.max())
    span = high - low or max(abs(high), 1.0) * 0.1
    ax.set_ylim(low - 0.05 * span, high + _LABEL_HEADROOM * span)


def _draw_forecast(ax: Any, forecast: ForecastOverlay, last_x: float, last_value: float) -> None:
    """The forecast's predicted line from the latest measured value on, and its band."""
    x = np.concatenate([[last_x], _days(forecast.times_ns)])
    value = np.concatenate([[last_value], np.asarray(forecast.value, dtype=np.float64)])
    low = np.concatenate([[last_value], np.asarray(forecast.low, dtype=np.float64)])
    high = np.concatenate([[last_value], np.asarray(forecast.high, dtype=np.float64)])
    ax.fill_between(x, low, high, color=FORECAST_COLOR, alpha=0.15, lw=0, label="forecast band")
    ax.plot(
        x, value, color=FORECAST_COLOR, linestyle="--", marker="o", markersize=3, label="forecast"
    )


def _region_text(site: Any, reference: Reference) -> str:
    """What the report says of a site's region; an untracked site says it is untracked."""
    if reference.tracked:
        return f"region of {len(site.region_ids)} blocks"
    model = WarningSettings.from_dict(site.settings).extra.get("model")
    keys = "the rules alone" if model in (None, "none") else f"the rules and the model {model}"
    return (
        f"untracked blocks (block_tracking = none): the {reference.n_region} blocks nearest "
        f"the opening, chosen again in every epoch; no movement key, {keys}"
    )


@own_style
def plot_longest_h1(
    records: Sequence[EpochRecord],
    reference: Reference,
    settings: WarningSettings,
    path: Path,
    forecast: ForecastOverlay | None = None,
) -> Path:
    """The longest H1 bar against epoch, with its noise band and the level changes.

    An epoch the rules cannot judge (too gappy, no band) is a grey gap in
    every line, not the zero-length bar (a 100 % drop) that a barcode of too
    few blocks gives. ``forecast`` adds its line and band after the latest epoch.
    """
    plt = pyplot()
    x = _days([r.time_ns for r in records])
    observations = [observe(r) for r in records]
    bands = [drop_band(reference, obs) for obs in observations]
    judged = [usable(r.findings, b) for r, b in zip(records, bands, strict=True)]
    nan = float("nan")
    # An untracked site is measured by the longest bar's death (docs/TOPOLOGY.md).
    measure = (
        (lambda r: r.features.get("h1_longest_length", nan))
        if reference.tracked
        else (lambda r: hole_measure(reference, r.features))
    )
    lengths = np.array(
        [measure(r) if ok else nan for r, ok in zip(records, judged, strict=True)],
        dtype=np.float64,
    )
    # Per epoch: the reference on that epoch's detected blocks, as the rules compare.
    ref = np.array(
        [
            reference_length(reference, obs) if ok else nan
            for obs, ok in zip(observations, judged, strict=True)
        ],
        dtype=np.float64,
    )
    drop_low, drop_high = np.array(
        [b if b is not None and ok else (nan, nan) for b, ok in zip(bands, judged, strict=True)],
        dtype=np.float64,
    ).T
    low, high = ref * (1 - drop_high), ref * (1 - drop_low)
    critical = ref * (1 - settings.critical_factor * drop_high)

    edges = _edges(x)
    fig, ax = plt.subplots(figsize=(11, 4.1), layout="constrained")
    _shade_unusable(ax, edges, judged)
    sx, s_low = _steps(edges, low)
    ax.fill_between(
        sx,
        s_low,
        _steps(edges, high)[1],
        color="#90caf9",
        alpha=0.6,
        lw=0,
        label="noise band (measurement noise alone)",
    )
    ax.plot(sx, _steps(edges, ref)[1], color="#1565c0", linewidth=0.8, label="reference")
    ax.plot(
        sx,
        _steps(edges, critical)[1],
        color=LEVEL_COLORS[Level.CRITICAL],
        linestyle="--",
        linewidth=1,
        label="CRITICAL drop",
    )
    ax.plot(x, lengths, color=MEASURED_COLOR, linewidth=1, label="longest H1 bar")
    _mark_levels(ax, x, lengths, records, size=26)
    extent = [lengths, ref, low, high, critical]
    if forecast is not None:
        measured = np.flatnonzero(np.isfinite(lengths))
        if measured.size:
            last = int(measured[-1])
            _draw_forecast(ax, forecast, float(x[last]), float(lengths[last]))
        extent += [np.asarray(forecast.low), np.asarray(forecast.high)]
        edges = np.concatenate([edges, _edges(_days(forecast.times_ns))[1:]])
    _headroom(ax, *extent)
    _label_level_changes(ax, x, records)
    _time_axis(ax, edges)
    ax.set_ylabel("longest H1 bar (m)" if reference.tracked else "longest H1 bar's death (m)")
    ax.grid(alpha=0.3)
    fig.legend(loc="outside lower center", ncol=5, fontsize=8, frameon=False)
    return _save(fig, path)


@own_style
def plot_h1_count(records: Sequence[EpochRecord], reference: Reference, path: Path) -> Path:
    """The number of H1 bars against epoch, with what noise alone gives on the reference."""
    plt = pyplot()
    from matplotlib.ticker import MaxNLocator

    x = _days([r.time_ns for r in records])
    judged = [usable(r.findings, drop_band(reference, observe(r))) for r in records]
    counts = np.array(
        [
            r.features.get("h1_count", np.nan) if ok else np.nan
            for r, ok in zip(records, judged, strict=True)
        ],
        dtype=np.float64,
    )
    edges = _edges(x)
    fig, ax = plt.subplots(figsize=(5.6, 4.0), layout="constrained")
    _shade_unusable(ax, edges, judged)
    ax.plot(x, counts, color=MEASURED_COLOR, linewidth=1, label="H1 bars")
    _mark_levels(ax, x, counts, records, size=20)
    extent = [counts]
    if reference.band is not None:
        ax.axhline(
            reference.band.count_high,
            color="#1565c0",
            linestyle=":",
            linewidth=1,
            label="most H1 bars noise alone gives",
        )
        extent.append(np.array([reference.band.count_high], dtype=np.float64))
    values = np.concatenate(extent)
    values = values[np.isfinite(values)]
    if values.size:
        # At least two whole numbers in view, or the integer locator gives fractions.
        low, high = float(values.min()), float(values.max())
        pad = 1.0 + 0.1 * max(high - low, 2.0)
        ax.set_ylim(low - pad, high + pad)
    ax.yaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=2))
    _time_axis(ax, edges)
    ax.set_ylabel("H1 bars")
    ax.grid(alpha=0.3)
    fig.legend(loc="outside lower center", ncol=2, fontsize=8, frameon=False)
    return _save(fig, path)


def _save(fig: Any, path: Path) -> Path:
    """Write (110 dpi) and close a figure laid out by its constrained layout."""
    fig.savefig(path, dpi=110)
    pyplot().close(fig)
    return path


def epoch_time_ns(text: str) -> int:
    """An ``--epoch`` value as nanoseconds since 1970; ValueError if it is not an ISO time."""
    try:
        return int(np.datetime64(text.rstrip("Z"), "ns").astype(np.int64))
    except ValueError:
        raise ValueError(f"{text!r} is not an ISO time") from None


def _select(records: Sequence[EpochRecord], wanted: Sequence[str]) -> list[int]:
    by_time = {int(r.time_ns): i for i, r in enumerate(records)}
    out = []
    for text in wanted:
        try:
            t = epoch_time_ns(text)
        except ValueError as exc:
            raise ReportError(f"--epoch {exc}") from None
        if t not in by_time:
            raise ReportError(f"--epoch {text!r}: no such epoch of this site in the store")
        out.append(by_time[t])
    return sorted(set(out))


def age_text(seconds: float) -> str:
    """An age as a person says it: ``40 s``, ``12 min``, ``5 h``, ``3 days``."""
    if seconds < 0:
        return f"{age_text(-seconds)} in the future (check the survey's clock)"
    for unit, size, above in (("days", 86_400, 172_800), ("h", 3600, 5400), ("min", 60, 90)):
        if seconds >= above:
            return f"{seconds / size:.0f} {unit}"
    return f"{seconds:.0f} s"


def _percent(value: float | None) -> str:
    return "unknown" if value is None else f"{value:.2%}"


def _metres(value: float | None) -> str:
    return "unknown" if value is None else f"{value:.3f} m"


def _level_style(name: str) -> str:
    level = Level[name]
    return f"background:{LEVEL_COLORS[level]};color:{LEVEL_TEXT_COLORS[level]}"


def _summary_html(
    status: Mapping[str, Any], forecast_line: str | None, reference_length_m: float
) -> str:
    """The page's top: level, latest epoch and its age, drop against band, why, forecast.

    ``forecast_line`` is one sentence of a forecast (:class:`ForecastOverlay`),
    shown after the drop; absent when no forecast is given.
    """
    e = html.escape
    level = status["level"]
    event = "" if status["event"] is None else f" (event {status['event']})"
    facts = [
        f"latest epoch <b>{e(status['latest_epoch'])}</b>{e(event)}, "
        f"{e(age_text(status['age_s']))} old"
    ]
    if status["relative_drop"] is not None:
        facts.append(
            f"drop <b>{_percent(status['relative_drop'])}</b> of the longest H1 bar "
            f"({_metres(status['reference_h1_longest_length'])} at the reference on the blocks "
            f"detected, {_metres(status['h1_longest_length'])} now); noise band "
            f"{_percent(status['noise_band_low'])} to {_percent(status['noise_band_high'])}, "
            f"CRITICAL beyond {_percent(status['critical_drop'])}"
        )
    else:
        facts.append(
            "drop <b>unknown</b>: the latest epoch cannot be judged (too few blocks detected, "
            f"or no noise band); reference {reference_length_m:.3f} m "
            f"at {e(status['reference_epoch'])}"
        )
    if forecast_line:
        facts.append(f"forecast: {e(forecast_line)}")
    why = [
        f'<li><span class="tag" style="{_level_style(f["level"])}">{e(f["level"])}</span> '
        f"{e(f['rule'])}: {e(f['reason'])}</li>"
        for f in status["findings"]
    ] or [f"<li>{e(status['reason'])}</li>"]
    return (
        f'<p><span id="level" class="level" style="{_level_style(level)}">{e(level)}</span></p>'
        '<ul class="facts">' + "".join(f"<li>{f}</li>" for f in facts) + "</ul>"
        '<h2>Why</h2><ul class="why">' + "".join(why) + "</ul>"
    )


def _epoch_table_html(rows: Sequence[Mapping[str, Any]], reference_time: str) -> str:
    """One line per epoch: time, event, level, drop, H1 count, diagram distance, undetected blocks.

    The reference epoch's line is bold. The distance is the H1 diagram's
    1-Wasserstein distance to the reference's (m; docs/MONITORING.md): every
    bar's change at once, where the drop follows one bar.
    """
    e = html.escape
    head = "".join(
        f"<th>{h}</th>"
        for h in (
            "time",
            "event",
            "level",
            "drop",
            "H1 bars",
            "H1 distance<br>to reference",
            "undetected<br>blocks",
        )
    )
    lines = []
    for r in rows:
        cells = [
            e(r["time"]),
            "" if r["event"] is None else str(r["event"]),
            f'<span class="tag" style="{_level_style(r["level"])}">{e(r["level"])}</span>',
            _percent(r["relative_drop"]) if r["usable"] else "unknown",
            "" if r["h1_count"] is None else str(r["h1_count"]),
            _metres(r.get("h1_wasserstein_reference")),
            "" if r["n_missing"] is None else str(r["n_missing"]),
        ]
        row = ' class="reference"' if r["time"] == reference_time else ""
        lines.append(f"<tr{row}>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    body = "".join(lines)
    return f'<table class="epochs"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


_STYLE = (
    "body{font-family:system-ui,sans-serif;max-width:1200px;margin:0 auto;padding:0 16px;"
    "color:#212121;line-height:1.35}"
    "h1{font-size:1.5em;margin:.6em 0 .2em}h2{font-size:1.1em;margin:1em 0 .3em}"
    ".level{display:inline-block;padding:.15em .6em;border-radius:4px;font-size:1.8em;"
    "font-weight:bold;margin:0}"
    ".tag{display:inline-block;padding:0 .4em;border-radius:3px;font-size:.85em;"
    "font-weight:bold}"
    "ul.facts,ul.why{margin:.3em 0;padding-left:1.2em}"
    "img{max-width:100%;height:auto;display:block}"
    "table.epochs{border-collapse:collapse;font-size:.9em}"
    "table.epochs th,table.epochs td{padding:1px 8px;text-align:right;"
    "border-bottom:1px solid #e0e0e0}"
    "table.epochs tr.reference{font-weight:bold}table.epochs td:nth-child(3){text-align:center}"
    "table.epochs td:first-child,table.epochs th:first-child{text-align:left}"
    ".side{display:flex;flex-wrap:wrap;gap:16px;align-items:flex-start}"
    ".side table{flex:none}.side figure{flex:1 1 420px}"
    ".barcodes{display:grid;grid-template-columns:repeat(auto-fill,minmax(340px,1fr));gap:8px}"
    "figure{margin:0}figcaption{font-size:.85em;color:#555}"
    "footer{margin:1.5em 0 1em;padding-top:.5em;border-top:1px solid #e0e0e0;font-size:.85em;"
    "color:#555}"
)


def stored_overlay(store: Store, site_id: str) -> ForecastOverlay | None:
    """The site's stored forecast of the longest H1 bar as a :class:`ForecastOverlay`.

    None where the site has no current forecast or it has no steps (too few
    epochs for the LS-SVM); the summary line says the epochs to CRITICAL,
    the method and why (``gprwarn forecast`` gives the whole table).
    """
    from gprwarn.site.forecast import forecast_series, stored_forecast

    forecast = stored_forecast(store, site_id)
    if not forecast or not forecast.get("steps"):
        return None
    times, value, low, high = forecast_series(forecast)
    if any(v is None for v in (*value, *low, *high)):
        return None
    critical_in = forecast.get("critical_in")
    when = (
        f"not within {forecast.get('horizon')} epochs"
        if critical_in is None
        else f"in {critical_in} epochs"
    )
    summary = f"CRITICAL expected {when} ({forecast.get('method')}: {forecast.get('reason')})"
    return ForecastOverlay(times, value, low, high, summary)  # type: ignore[arg-type]


def make_report(
    store: Store,
    site_id: str,
    out_dir: str | os.PathLike[str],
    *,
    epochs: Sequence[str] | None = None,
    forecast: ForecastOverlay | None = None,
    now_s: float | None = None,
) -> Path:
    """Write the site's page, pictures and CSV into ``out_dir``; return the page's path.

    Parameters
    ----------
    epochs
        ISO times of the epochs to draw barcodes of; default :func:`choose_epochs`.
    forecast
        A forecast of the longest H1 bar: drawn on its chart, and its
        ``summary`` line shown at the top. None (the default): no forecast.
    now_s
        The time the page is generated at (s since 1970; default now): the
        latest epoch's age and the footer.
    """
    site = store.get_site(site_id)
    if site is None:
        raise ReportError(f"site {site_id!r} is not in the store")
    records = store.epochs(site_id)
    if not records:
        raise ReportError(f"site {site_id!r} has no epoch in the store")
    now_s = time.time() if now_s is None else now_s
    reference = Reference.from_dict(site.reference)
    settings = WarningSettings.from_dict(site.settings)
    status = site_status(store, site_id, now_s=now_s)
    rows = history_rows(store, site_id)
    # The epochs asked for first: a page that cannot be made leaves no directory behind.
    chosen = _select(records, epochs) if epochs else choose_epochs(records, site.reference_ns)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    plot_longest_h1(records, reference, settings, out / "longest_h1.png", forecast)
    plot_h1_count(records, reference, out / "h1_count.png")
    with open(out / "history.csv", "w", encoding="utf-8", newline="") as stream:
        write_history_csv(rows, stream)
    scale = (
        max(
            (
                float(d[np.isfinite(d[:, 1]), 1].max())
                for r in records
                for d in r.diagrams
                if np.isfinite(d[:, 1]).any()
            ),
            default=1.0,
        )
        * 1.08
    )
    barcodes = []
    for i in chosen:
        r = records[i]
        role = (
            "reference"
            if r.time_ns == site.reference_ns
            else "latest"
            if i == len(records) - 1
            else "level change"
            if i and r.level != records[i - 1].level
            else "epoch"
        )
        event = "" if r.event is None else f", event {r.event}"
        caption = f"{role}: {iso_time(r.time_ns)}{event}, {Level(r.level).name}"
        name = f"barcode_{_stamp(r)}.png"
        plot_barcode(r.diagrams, caption, out / name, scale=scale)
        barcodes.append((name, caption))

    e = html.escape
    forecast_line = None if forecast is None else forecast.summary
    figures = "".join(
        f'<figure><img src="{e(n)}" alt="barcode, {e(c)}"></figure>' for n, c in barcodes
    )
    body = (
        f"<header><h1>gprwarn report: {e(site_id)}</h1>"
        f"{_summary_html(status, forecast_line, reference.h1_longest_length)}"
        "</header>"
        "<section><h2>The tunnel's hole: the longest H1 bar</h2>"
        '<img src="longest_h1.png" alt="longest H1 bar against epoch, with its noise band '
        'and the level changes"></section>'
        f"<section><h2>Epochs ({len(rows)})</h2>"
        f'<div class="side">{_epoch_table_html(rows, iso_time(site.reference_ns))}'
        '<figure><img src="h1_count.png" alt="number of H1 bars against epoch">'
        "<figcaption>Holes in the region: the number of H1 bars</figcaption></figure></div>"
        "<p>The reference epoch in bold. "
        '<a href="history.csv">history.csv</a>: every epoch with all its features, '
        "as <code>gprwarn history --csv</code> prints it</p></section>"
        "<section><h2>Barcodes: the reference, each level change, the latest</h2>"
        f'<div class="barcodes">{figures}</div></section>'
        f"<footer>generated {e(iso_time(int(now_s) * 1_000_000_000))} by gprwarn {e(__version__)} "
        f"from the store alone; {e(_region_text(site, reference))}, "
        f"reference epoch {e(iso_time(site.reference_ns))}</footer>"
    )
    index = out / "index.html"
    index.write_text(
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>gprwarn: {e(site_id)} {e(status['level'])}</title>"
        f"<style>{_STYLE}</style></head><body>{body}</body></html>\n",
        encoding="utf-8",
    )
    return index
