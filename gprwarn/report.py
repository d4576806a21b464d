"""``gprwarn report``: pictures an engineer looks at rather than reads.

For one site, from the store alone (no survey file is needed):

- ``barcode_<time>.png`` for chosen epochs: H0 bars above H1 bars, as the
  study draws them, the longest H1 bar (the tunnel's hole) highlighted;
- ``longest_h1.png``: the longest H1 bar against epoch, with the noise band
  around the reference, the CRITICAL line and the level changes marked;
- ``h1_count.png``: the number of H1 bars against epoch;
- ``index.html`` showing them with the site's numbers.

matplotlib runs on the Agg backend (no display needed, safe under cron).
"""

from __future__ import annotations

import html
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from gprwarn.core import (
    Level,
    Reference,
    WarningSettings,
    drop_band,
    observe,
    reason_of,
    reference_length,
    relative_drop,
)
from gprwarn.exceptions import ReportError
from gprwarn.formatting import iso_time
from gprwarn.site.status import usable
from gprwarn.store import EpochRecord, Store

LEVEL_COLORS = {
    Level.OK: "#2e7d32",
    Level.WARNING: "#f9a825",
    Level.CRITICAL: "#c62828",
    Level.UNKNOWN: "#757575",
}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _time(record: EpochRecord) -> np.datetime64:
    return np.datetime64(int(record.time_ns), "ns")


def _stamp(record: EpochRecord) -> str:
    return np.datetime_as_string(_time(record), unit="s").replace(":", "")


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


def plot_barcode(
    diagrams: Sequence[npt.NDArray[np.float64]], title: str, path: Path, scale: float | None = None
) -> Path:
    """One barcode picture: H0 above H1, bars sorted by birth then length.

    Infinite bars are drawn to the right edge with an arrow head.
    """
    plt = _pyplot()
    finite = [d[np.isfinite(d[:, 1]), 1] for d in diagrams if len(d)]
    top = scale or max((float(f.max()) for f in finite if f.size), default=1.0) * 1.08
    heights = [max(len(d), 1) for d in diagrams[:2]]
    fig, axes = plt.subplots(
        2, 1, figsize=(7, 6), sharex=True, gridspec_kw={"height_ratios": heights}
    )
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
            color = (
                "#c62828"
                if dim == 1 and row == longest
                else ("#1565c0" if dim == 0 else "#455a64")
            )
            ax.plot([birth, end], [row, row], color=color, linewidth=1.6, solid_capstyle="butt")
            if not np.isfinite(death):
                ax.plot(end, row, marker=">", color=color, markersize=4)
        ax.set_ylim(-1, max(len(diagram), 1))
        ax.set_yticks([])
        ax.set_ylabel(f"H{dim} ({len(diagram)} bars)")
        ax.grid(axis="x", alpha=0.3)
    axes[-1].set_xlim(0, top)
    axes[-1].set_xlabel("edge length ε (m)")
    axes[0].set_title(title)
    return _save(fig, path)


def _mark_levels(
    ax: Any,
    times: npt.NDArray[Any],
    values: npt.NDArray[np.float64],
    records: Sequence[EpochRecord],
    size: float,
) -> None:
    """One dot per epoch in the colour of its level, each level once in the legend."""
    for level in Level:
        mask = np.array([r.level == level for r in records])
        if mask.any():
            ax.scatter(
                times[mask],
                values[mask],
                color=LEVEL_COLORS[level],
                zorder=3,
                s=size,
                label=level.name,
            )


def plot_longest_h1(
    records: Sequence[EpochRecord], reference: Reference, settings: WarningSettings, path: Path
) -> Path:
    """The longest H1 bar against epoch, with its noise band and the level changes."""
    plt = _pyplot()
    times = np.array([_time(r) for r in records])
    observations = [observe(r) for r in records]
    bands = [drop_band(reference, obs) for obs in observations]
    # An epoch the rules cannot judge (too gappy, no band) is a gap in the line, not
    # the zero-length bar (a 100 % drop) that a barcode of too few blocks gives.
    lengths = np.array(
        [
            r.features.get("h1_longest_length", np.nan) if usable(r.findings, b) else np.nan
            for r, b in zip(records, bands, strict=True)
        ],
        dtype=np.float64,
    )
    # Per epoch: the reference on that epoch's detected blocks, as the rules compare.
    ref = np.array([reference_length(reference, obs) for obs in observations])
    fig, ax = plt.subplots(figsize=(9, 4.5))
    if all(b is not None for b in bands):
        drop_low, drop_high = np.array(bands, dtype=np.float64).T
        low = ref * (1 - drop_high)
        high = ref * (1 - drop_low)
        critical = ref * (1 - settings.critical_factor * drop_high)
        ax.fill_between(
            times,
            low,
            high,
            step="mid",
            color="#90caf9",
            alpha=0.5,
            label="noise band (measurement noise alone)",
        )
        ax.plot(
            times,
            critical,
            drawstyle="steps-mid",
            color=LEVEL_COLORS[Level.CRITICAL],
            linestyle="--",
            linewidth=1,
            label="CRITICAL drop",
        )
    ax.plot(times, ref, drawstyle="steps-mid", color="#1565c0", linewidth=0.8, label="reference")
    ax.plot(times, lengths, color="black", linewidth=1)
    _mark_levels(ax, times, lengths, records, size=28)
    for i in range(1, len(records)):
        if records[i].level != records[i - 1].level:
            level = Level(records[i].level)
            ax.axvline(times[i], color=LEVEL_COLORS[level], linewidth=1, alpha=0.8)
            ax.annotate(
                f"→ {level.name}",
                (times[i], ax.get_ylim()[1]),
                rotation=90,
                va="top",
                ha="right",
                fontsize=8,
                color=LEVEL_COLORS[level],
            )
    ax.set_ylabel("longest H1 bar (m)")
    ax.set_xlabel("epoch")
    ax.set_title("The tunnel's hole: length of the longest H1 bar")
    ax.legend(fontsize=8, loc="lower left")
    ax.grid(alpha=0.3)
    fig.autofmt_xdate()
    return _save(fig, path)


def plot_h1_count(records: Sequence[EpochRecord], reference: Reference, path: Path) -> Path:
    """The number of H1 bars against epoch, with what noise alone gives on the reference."""
    plt = _pyplot()
    times = np.array([_time(r) for r in records])
    counts = np.array([r.features.get("h1_count", np.nan) for r in records])
    fig, ax = plt.subplots(figsize=(9, 3.5))
    ax.step(times, counts, where="mid", color="black", linewidth=1)
    _mark_levels(ax, times, counts, records, size=22)
    if reference.band is not None:
        ax.axhline(
            reference.band.count_high,
            color="#1565c0",
            linestyle=":",
            linewidth=1,
            label="most H1 bars noise gives on the reference",
        )
    ax.set_ylabel("H1 bars")
    ax.set_xlabel("epoch")
    ax.set_title("Holes in the region: number of H1 bars")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.autofmt_xdate()
    return _save(fig, path)


def _save(fig: Any, path: Path) -> Path:
    """Lay out, write (110 dpi) and close a figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _pyplot().close(fig)
    return path


def _select(records: Sequence[EpochRecord], wanted: Sequence[str]) -> list[int]:
    by_time = {int(r.time_ns): i for i, r in enumerate(records)}
    out = []
    for text in wanted:
        try:
            t = int(np.datetime64(text.rstrip("Z"), "ns").astype(np.int64))
        except ValueError:
            raise ReportError(f"--epoch {text!r} is not an ISO time") from None
        if t not in by_time:
            raise ReportError(f"--epoch {text!r}: no such epoch of this site in the store")
        out.append(by_time[t])
    return sorted(set(out))


def make_report(
    store: Store,
    site_id: str,
    out_dir: str | os.PathLike[str],
    *,
    epochs: Sequence[str] | None = None,
) -> Path:
    """Write the site's pictures and ``index.html`` into ``out_dir``; return the index path.

    Parameters
    ----------
    epochs
        ISO times of the epochs to draw barcodes of; default :func:`choose_epochs`.
    """
    site = store.get_site(site_id)
    if site is None:
        raise ReportError(f"site {site_id!r} is not in the store")
    records = store.epochs(site_id)
    if not records:
        raise ReportError(f"site {site_id!r} has no epoch in the store")
    reference = Reference.from_dict(site.reference)
    settings = WarningSettings.from_dict(site.settings)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    chosen = _select(records, epochs) if epochs else choose_epochs(records, site.reference_ns)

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
    pictures: list[tuple[str, str]] = [
        (
            plot_longest_h1(records, reference, settings, out / "longest_h1.png").name,
            "Longest H1 bar against epoch",
        ),
        (plot_h1_count(records, reference, out / "h1_count.png").name, "H1 count against epoch"),
    ]
    for i in chosen:
        r = records[i]
        when = iso_time(r.time_ns)
        event = "" if r.event is None else f", event {r.event}"
        title = f"{site_id}: {when}{event}: {Level(r.level).name}"
        name = f"barcode_{_stamp(r)}.png"
        plot_barcode(r.diagrams, title, out / name, scale=scale)
        pictures.append((name, f"Barcode {when}{event} ({Level(r.level).name})"))

    latest = records[-1]
    judged = usable(latest.findings, drop_band(reference, observe(latest)))
    drop = f"{relative_drop(reference, observe(latest)):.2%}" if judged else "unknown"
    rows = [
        ("reference epoch", iso_time(site.reference_ns)),
        ("reference longest H1 bar", f"{reference.h1_longest_length:.3f} m"),
        ("region", f"{len(site.region_ids)} blocks"),
        ("epochs", str(len(records))),
        ("latest level", Level(latest.level).name),
        ("latest drop", drop),
        ("why", reason_of(latest.findings, "-")),
    ]
    table = "\n".join(
        f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in rows
    )
    figures = "\n".join(
        f'<figure><img src="{html.escape(n)}" alt="{html.escape(c)}">'
        f"<figcaption>{html.escape(c)}</figcaption></figure>"
        for n, c in pictures
    )
    index = out / "index.html"
    index.write_text(
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>gprwarn: {html.escape(site_id)}</title>"
        "<style>body{font-family:sans-serif;max-width:960px;margin:auto}"
        "img{max-width:100%}th{text-align:left;padding-right:1em}</style></head><body>"
        f"<h1>gprwarn report: {html.escape(site_id)}</h1><table>{table}</table>"
        f"{figures}</body></html>\n",
        encoding="utf-8",
    )
    return index
