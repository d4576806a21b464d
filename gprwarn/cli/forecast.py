"""``gprwarn forecast``: how many more surveys until a site goes red, and by which method."""

from __future__ import annotations

import json
from typing import Any

import click

from gprwarn.cli.options import db_option, json_option

#: The keys of the JSON object, in order (every one always present; null: unknown).
JSON_KEYS: tuple[str, ...] = (
    "site_id",
    "source",
    "origin",
    "epochs",
    "level_now",
    "horizon",
    "measure",
    "critical_in",
    "low",
    "high",
    "method",
    "reason",
    "steps",
    "methods",
)

_METHOD_LABELS = {
    "lssvm": "LS-SVM",
    "inverse_velocity": "inverse velocity",
    "naive": "naive last trend",
    "combination": "combination",
    "observed": "observed",
}


@click.command()
@click.argument("site")
@db_option
@click.option(
    "--steps",
    type=click.IntRange(min=1, max=50),
    default=None,
    help="Epochs ahead. Default: the forecast ingest stored with the latest epoch (5 ahead); "
    "another number is computed now from the stored history.",
)
@json_option(
    "One JSON object: site_id, steps (one object per future epoch), critical_in (epochs, or "
    "null), its range, method and reason, and each method's own answer."
)
def forecast(site: str, db: str | None, steps: int | None, as_json: bool) -> None:
    """The forecast of SITE: its features a few epochs ahead and the epochs to CRITICAL.

    Per future epoch, the LS-SVM's forecast: the predicted longest H1 bar (as
    a drop, against the CRITICAL line; its death on an untracked site), H1
    count, their 90 % intervals and the level the site's own rules give them.
    Then the expected epochs to CRITICAL with its range, or "not within the
    horizon", from the shipped method (today the naive last trend, the
    smallest error on the training campaign: docs/EVALUATION.md) and why, and
    each method's own answer (LS-SVM, inverse velocity on the movement, their
    combination, naive). Exit status 0, or 1 when the site is not in the store
    or the store cannot be read (one line).
    """
    from gprwarn.cli.errors import one_line_errors

    with one_line_errors("forecast"):
        from gprwarn.site.forecast import forecast_of
        from gprwarn.store import open_store

        with open_store(db, read_only=True) as store:
            try:
                result = forecast_of(store, site, steps=steps)
            except KeyError:
                click.echo(f"gprwarn forecast: site {site!r} is not in the store", err=True)
                raise SystemExit(1) from None
    out = _json(result)
    if as_json:
        click.echo(json.dumps(out, indent=2, allow_nan=False))
    else:
        click.echo(_text(out))


def _json(result: dict[str, Any]) -> dict[str, Any]:
    from gprwarn.formatting import iso_time
    from gprwarn.plainfile import jsonable

    origin = result.get("origin_ns")
    row = {k: result.get(k) for k in JSON_KEYS}
    row["origin"] = None if origin is None else iso_time(int(origin))
    steps = []
    for s in result.get("steps") or []:
        step = {"step": s["step"], "time": iso_time(int(s["time_ns"]))}
        step.update((k, v) for k, v in s.items() if k not in ("step", "time_ns"))
        steps.append(step)
    row["steps"] = steps
    row["methods"] = result.get("methods") or {}
    return dict(jsonable(row))


def _fmt(value: float | None, spec: str) -> str:
    return "?" if value is None else format(value, spec)


def _range(bound: dict[str, Any], spec: str) -> str:
    return (
        f"{_fmt(bound['value'], spec)} [{_fmt(bound['low'], spec)}, {_fmt(bound['high'], spec)}]"
    )


def _levels(step: dict[str, Any]) -> str:
    level, low, high = step["level"], step["level_low"], step["level_high"]
    return level if low == high == level else f"{level} ({low}-{high})"


def _answer(out: dict[str, Any]) -> str:
    n = out["critical_in"]
    method = _METHOD_LABELS.get(str(out["method"]), str(out["method"]))
    if n is None:
        head = "not within the horizon" if out["steps"] else "unknown"
        return f"critical in: {head}: {out['reason']}"
    low, high = out["low"], out["high"]
    spread = "" if low is None or high is None or low == high == n else f" ({low}-{high})"
    return f"critical in: {n} epoch{'s' * (n != 1)}{spread}, {method}: {out['reason']}"


def _text(out: dict[str, Any]) -> str:
    where = "stored at ingest" if out["source"] == "stored" else "computed now"
    lines = [
        f"site {out['site_id']}: latest epoch {out['origin']} ({out['epochs']} epochs), "
        f"{out['level_now']}; forecast {out['horizon']} epochs ahead, {where}"
    ]
    if out["steps"]:
        # An untracked site's hole is measured by the longest bar's death (docs/TOPOLOGY.md).
        measure = "H1 death (m)" if out.get("measure") == "death" else "H1 longest (m)"
        lines.append("the LS-SVM's forecast of the features, as the site's rules judge it:")
        lines.append(
            f"{'step':>4}  {'time':<20}  {'drop [90 %]':<25}  {'critical':>8}  "
            f"{measure + ' [90 %]':<26}  {'H1 count [90 %]':<20}  level"
        )
        for s in out["steps"]:
            f = s["features"]
            lines.append(
                f"{s['step']:>4}  {s['time']:<20}  {_range(s['drop'], '.2%'):<25}  "
                f"{_fmt(s['critical_drop'], '.2%'):>8}  "
                f"{_range(f['h1_longest_length'], '.3f'):<26}  "
                f"{_range(f['h1_count'], '.1f'):<20}  {_levels(s)}"
            )
    lines.append(_answer(out))
    for name, m in (out["methods"] or {}).items():
        n = "-" if m["critical_in"] is None else m["critical_in"]
        lines.append(f"  {_METHOD_LABELS.get(name, name)}: {n}: {m['reason']}")
    return "\n".join(lines)
