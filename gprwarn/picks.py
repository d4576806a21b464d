"""Block picks in CSV: the long format a GPR interpretation exports, to and from a survey.

One row per block per epoch (a detection): the epoch's instant, the block's
id, its centroid and, optionally, its third coordinate, its uncertainty and
the epoch's event. ``docs/SURVEY_FORMAT.md`` ("Block picks in CSV") is the
contract; :func:`read_picks` builds a :class:`gprwarn.survey.Survey` that
:func:`gprwarn.survey.write_survey` writes, and :func:`write_picks` is its
inverse, so survey -> CSV -> survey returns the same epochs.

Every bad cell of every file is reported at once, each naming the file, the
line, the column and the rule; a file with one bad row gives no survey.
"""

from __future__ import annotations

import csv
import datetime as dt
import decimal
import os
import re
import tempfile
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from decimal import Decimal
from pathlib import Path

import numpy as np
import numpy.typing as npt

from gprwarn.exceptions import PicksError
from gprwarn.survey import Opening, Survey, site_id_problem

#: The columns a picks file may have, by the name of the survey variable each fills.
FIELDS = ("time", "block_id", "x", "y", "z", "sigma", "event")
REQUIRED_FIELDS = ("time", "block_id", "x", "y")
#: The columns untracked picks need: a block has no identity from survey to survey.
UNTRACKED_REQUIRED_FIELDS = ("time", "x", "y")

#: Metres in one length unit, as exact decimals (1 ft = 0.3048 m by definition).
LENGTH_UNITS: dict[str, Decimal] = {
    "m": Decimal(1),
    "cm": Decimal("0.01"),
    "mm": Decimal("0.001"),
    "ft": Decimal("0.3048"),
}

#: Nanoseconds in one unit of numeric times (``--time-units "UNIT since INSTANT"``).
_NS_PER: dict[str, int] = {
    "nanoseconds": 1,
    "microseconds": 1_000,
    "milliseconds": 1_000_000,
    "seconds": 1_000_000_000,
    "minutes": 60_000_000_000,
    "hours": 3_600_000_000_000,
    "days": 86_400_000_000_000,
}

# An ISO 8601 instant with its UTC offset; the fraction is split off because
# datetime keeps microseconds only and an epoch may be given to the nanosecond.
_ISO = re.compile(
    r"^(?P<date>\d{4}-\d{2}-\d{2})[T ](?P<clock>\d{2}:\d{2}(?::\d{2})?)"
    r"(?:[.,](?P<fraction>\d+))?(?P<offset>Z|[+-]\d{2}(?::?\d{2})?)$",
    re.IGNORECASE,
)
_EPOCH = dt.datetime(1970, 1, 1, tzinfo=dt.timezone.utc)
# Enough digits that a product of a cell and a unit is exact before it is rounded once, to float.
_EXACT = decimal.Context(prec=80)
_INT64 = np.iinfo(np.int64)


@dataclass(frozen=True)
class PickProblem:
    """One bad cell (or header) of a picks file."""

    file: str
    line: int
    column: str
    rule: str

    def __str__(self) -> str:
        return f"{self.file}:{self.line}: {self.column}: {self.rule}"


@dataclass(frozen=True)
class TimeUnits:
    """Numeric times: ``unit`` counted from ``origin_ns`` (ns since 1970, UTC)."""

    ns_per_unit: int
    origin_ns: int

    @classmethod
    def parse(cls, text: str) -> TimeUnits:
        """``"<unit> since <ISO 8601 instant with offset>"``: ``days since 2026-01-01T00:00Z``.

        Raises
        ------
        ValueError
            Naming what is wrong with ``text``.
        """
        unit, sep, origin = text.strip().partition(" since ")
        if not sep:
            raise ValueError(f"{text!r} is not '<unit> since <instant>'")
        unit = unit.strip().lower()
        ns_per = _NS_PER.get(unit) or _NS_PER.get(unit + "s")
        if ns_per is None:
            raise ValueError(f"unknown time unit {unit!r}; one of {', '.join(_NS_PER)}")
        return cls(ns_per, parse_instant(origin.strip()))

    def to_ns(self, text: str) -> int:
        """A number of units as ns since 1970, exactly; ValueError if not a whole ns."""
        ns = _EXACT.multiply(_decimal(text), self.ns_per_unit)
        if ns != ns.to_integral_value():
            raise ValueError(f"{text!r} is not a whole number of nanoseconds")
        return int(ns) + self.origin_ns


def parse_instant(text: str) -> int:
    """An ISO 8601 instant with its UTC offset, as nanoseconds since 1970 (UTC).

    ``2026-03-01T10:15:00+01:00``, ``2026-03-01T09:15:00Z``, fractions of a
    second to the nanosecond. An instant without an offset is refused: the
    same clock reading is another instant in another time zone.

    Raises
    ------
    ValueError
        Naming what is wrong with ``text``.
    """
    match = _ISO.match(text.strip())
    if match is None:
        raise ValueError(
            f"{text!r} is not an ISO 8601 instant with its UTC offset "
            "(e.g. 2026-03-01T10:15:00+01:00 or 2026-03-01T09:15:00Z)"
        )
    fraction = match["fraction"] or ""
    if len(fraction) > 9:
        raise ValueError(f"{text!r} is finer than a nanosecond")
    offset = match["offset"].upper()
    if offset != "Z" and len(offset) == 3:
        offset += ":00"
    elif offset != "Z" and ":" not in offset:
        offset = f"{offset[:3]}:{offset[3:]}"
    clock = match["clock"] if match["clock"].count(":") == 2 else match["clock"] + ":00"
    whole = f"{match['date']}T{clock}{'+00:00' if offset == 'Z' else offset}"
    try:
        instant = dt.datetime.fromisoformat(whole)
    except ValueError as exc:
        raise ValueError(f"{text!r} is not a valid instant: {exc}") from None
    seconds = (instant - _EPOCH) // dt.timedelta(seconds=1)
    return seconds * 1_000_000_000 + int(fraction.ljust(9, "0") or 0)


def format_instant(ns: int) -> str:
    """Nanoseconds since 1970 as ISO 8601 in UTC with ``Z``, to the finest digit needed."""
    seconds, rest = divmod(int(ns), 1_000_000_000)
    text = (_EPOCH + dt.timedelta(seconds=seconds)).strftime("%Y-%m-%dT%H:%M:%S")
    fraction = f"{rest:09d}".rstrip("0")
    return f"{text}.{fraction}Z" if fraction else f"{text}Z"


def to_metres(value: float, units: str) -> float:
    """A length given in ``units`` (a key of ``LENGTH_UNITS``) in metres, rounded once."""
    return float(_EXACT.multiply(Decimal(repr(float(value))), LENGTH_UNITS[units]))


def _metres(text: str, metres_per_unit: Decimal) -> float:
    """A length cell in metres, rounded once; ValueError if it is no finite float."""
    value = float(_EXACT.multiply(_decimal(text), metres_per_unit))
    if not np.isfinite(value):
        raise ValueError(f"{text!r} is beyond the range of a float")
    return value


def _decimal(text: str) -> Decimal:
    """A finite decimal number, or ValueError."""
    try:
        value = Decimal(text.strip())
    except decimal.InvalidOperation:
        raise ValueError(f"{text!r} is not a number") from None
    if not value.is_finite():
        raise ValueError(f"{text!r} is not a finite number")
    return value


@dataclass
class _Row:
    file: str
    line: int
    time_ns: int
    block_id: int | None  # None: untracked picks
    coords: tuple[float, ...]
    sigma: float | None
    event: int | None


def read_picks(
    paths: Sequence[str | os.PathLike[str]],
    *,
    site_id: str,
    units: str = "m",
    time_units: str | None = None,
    columns: Mapping[str, str] | None = None,
    position_sigma: float | None = None,
    opening: Opening | None = None,
    untracked: bool = False,
) -> Survey:
    """The survey that block picks in CSV files give, one site.

    Parameters
    ----------
    paths
        CSV files with a header row; their rows together are the site's picks.
    site_id
        The site the picks belong to.
    units
        Length unit of the coordinates and of ``sigma`` (a key of
        ``LENGTH_UNITS``); converted to metres.
    time_units
        None: times are ISO 8601 instants with their UTC offset. Else
        ``"<unit> since <instant>"``: times are numbers of that unit.
    columns
        Field (of ``FIELDS``) -> column name in the header, for the columns
        not named as the field. ``z``, ``sigma`` and ``event`` are read when
        the header has them.
    position_sigma, opening
        The file-wide uncertainty and the opening's geometry, in metres.
    untracked
        The picks give no block identities (each survey's picks made afresh):
        no ``block_id`` column is needed, and one that is there is not read;
        each epoch's rows are dealt into slots in the order they come (the
        files in the order given), and the survey says ``block_tracking =
        "none"`` (docs/SURVEY_FORMAT.md).

    Raises
    ------
    PicksError
        Every bad header and cell of every file, each with its file, line and column.
    """
    problem = site_id_problem(site_id)
    if problem is not None:
        raise PicksError([PickProblem("(option)", 0, "--site-id", problem)])
    names = {field: field for field in FIELDS}
    for field, name in (columns or {}).items():
        if field not in names:
            raise ValueError(f"unknown picks field {field!r}; one of {', '.join(FIELDS)}")
        names[field] = name
    if units not in LENGTH_UNITS:
        raise ValueError(f"unknown length unit {units!r}; one of {', '.join(LENGTH_UNITS)}")
    clock = TimeUnits.parse(time_units) if time_units is not None else None

    problems: list[PickProblem] = []
    rows: list[_Row] = []
    first_dims: tuple[str, bool] | None = None
    required = UNTRACKED_REQUIRED_FIELDS if untracked else REQUIRED_FIELDS
    for path in paths:
        found, has_z = _read_file(
            str(path), names, set(columns or ()), LENGTH_UNITS[units], clock, problems, required
        )
        rows.extend(found)
        if has_z is None:
            continue
        if first_dims is None:
            first_dims = (str(path), has_z)
        elif has_z != first_dims[1]:
            rule = f"{'a' if has_z else 'no'} z column, where {first_dims[0]} has "
            rule += "none" if has_z else "one"
            problems.append(PickProblem(str(path), 1, names["z"], rule))
    if not problems and not rows:
        problems.append(PickProblem(str(paths[0]), 1, "(file)", "no picks (no data rows)"))
    if problems:
        raise PicksError(problems)
    arrays = _assemble(rows, names, problems, untracked)
    if problems:
        # in the order of the files and their lines, whichever check found each
        order = {str(p): k for k, p in enumerate(paths)}
        problems.sort(key=lambda p: (order.get(p.file, len(order)), p.line))
        raise PicksError(problems)
    return Survey(
        site_id=site_id.strip(),
        times=arrays.times,
        block_ids=arrays.block_ids,
        positions=arrays.positions,
        sigma=arrays.sigma,
        position_sigma=position_sigma,
        events=arrays.events,
        opening=opening,
        attrs={"source": "GPR block picks (CSV): " + ", ".join(Path(p).name for p in paths)},
        block_tracking="none" if untracked else "tracked",
    )


def _read_file(
    name: str,
    names: Mapping[str, str],
    asked: set[str],
    metres_per_unit: Decimal,
    clock: TimeUnits | None,
    problems: list[PickProblem],
    required: tuple[str, ...] = REQUIRED_FIELDS,
) -> tuple[list[_Row], bool | None]:
    """The rows of one file and whether it has z (None: no header read).

    Its problems are appended to ``problems``.
    """
    try:
        # utf-8-sig: spreadsheets write a byte-order mark before the header.
        handle = open(name, newline="", encoding="utf-8-sig")
    except OSError as exc:
        problems.append(PickProblem(name, 0, "(file)", exc.strerror or str(exc)))
        return [], None
    with handle:
        try:
            reader = csv.reader(handle, strict=True)
            header = [cell.strip() for cell in next(reader, [])]
            index = _header_index(name, header, names, asked, problems, required)
            if index is not None and "block_id" not in required:
                index.pop("block_id", None)  # untracked: a slot of its epoch, not an identity
            if index is None:
                return [], None
            rows = []
            for record in reader:
                line = reader.line_num
                if not any(cell.strip() for cell in record):
                    continue  # a blank line, as spreadsheets leave at the end
                row = _parse_row(
                    name, line, record, index, names, metres_per_unit, clock, problems
                )
                if row is not None:
                    rows.append(row)
        except UnicodeDecodeError as exc:
            problems.append(PickProblem(name, 0, "(file)", f"not UTF-8 text: {exc.reason}"))
            return [], None
        except csv.Error as exc:
            problems.append(PickProblem(name, reader.line_num, "(file)", f"not CSV: {exc}"))
            return [], None
    return rows, "z" in index


def _header_index(
    name: str,
    header: list[str],
    names: Mapping[str, str],
    asked: set[str],
    problems: list[PickProblem],
    required: tuple[str, ...] = REQUIRED_FIELDS,
) -> dict[str, int] | None:
    """Field -> column index; None (and a problem each) when a column is missing or twice."""
    before = len(problems)
    index: dict[str, int] = {}
    for field in FIELDS:
        column = names[field]
        count = header.count(column)
        if count > 1:
            problems.append(PickProblem(name, 1, column, "column appears more than once"))
        elif count == 1:
            index[field] = header.index(column)
        elif field in required or field in asked:
            hint = " (picks without block identities: --untracked)" if field == "block_id" else ""
            problems.append(
                PickProblem(
                    name, 1, column, f"required column is missing (header: {header}){hint}"
                )
            )
    return index if len(problems) == before else None


def _parse_row(
    name: str,
    line: int,
    record: list[str],
    index: Mapping[str, int],
    names: Mapping[str, str],
    metres_per_unit: Decimal,
    clock: TimeUnits | None,
    problems: list[PickProblem],
) -> _Row | None:
    """One row, or None with its problems appended."""
    before = len(problems)

    def cell(field: str) -> str | None:
        at = index.get(field)
        if at is None:
            return None
        return record[at].strip() if at < len(record) else ""

    def bad(field: str, rule: str) -> None:
        problems.append(PickProblem(name, line, names[field], rule))

    time_ns = block_id = event = None
    text = cell("time")
    try:
        if not text:
            raise ValueError("is empty")
        time_ns = clock.to_ns(text) if clock is not None else parse_instant(text)
        if not _INT64.min < time_ns <= _INT64.max:
            raise ValueError(f"{text!r} is outside the instants a survey holds (1678-2262)")
    except ValueError as exc:
        bad("time", str(exc))
    for field in ("block_id", "event"):
        text = cell(field)
        if text is None or (field == "event" and text == ""):
            continue
        try:
            value = int(text)
        except ValueError:
            bad(field, f"{text!r} is not an integer")
            continue
        if not _INT64.min <= value <= _INT64.max:
            bad(field, f"{text!r} does not fit in 64 bits")
            continue
        if field == "block_id":
            block_id = value
        else:
            event = value
    coords = []
    for field in ("x", "y", "z"):
        text = cell(field)
        if text is None:
            continue
        if not text:
            bad(field, "is empty: a row is a detection (give no row for an undetected block)")
            continue
        try:
            coords.append(_metres(text, metres_per_unit))
        except ValueError as exc:
            bad(field, str(exc))
    sigma = None
    text = cell("sigma")
    if text:
        try:
            sigma = _metres(text, metres_per_unit)
            if sigma <= 0:
                raise ValueError(f"{text!r} is not positive (leave it empty for unknown)")
        except ValueError as exc:
            bad("sigma", str(exc))
    if len(problems) != before:
        return None
    assert time_ns is not None and (block_id is not None or "block_id" not in index)
    return _Row(name, line, time_ns, block_id, tuple(coords), sigma, event)


@dataclass(frozen=True)
class _Arrays:
    times: npt.NDArray[np.datetime64]
    block_ids: npt.NDArray[np.int64]
    positions: npt.NDArray[np.float64]
    sigma: npt.NDArray[np.float64] | None
    events: npt.NDArray[np.int64] | None


def _assemble(
    rows: list[_Row], names: Mapping[str, str], problems: list[PickProblem], untracked: bool
) -> _Arrays:
    """The (epochs, blocks) arrays of the rows; a block without a row in an epoch is NaN.

    Tracked picks: a column per block id, each block picked once an epoch. Untracked
    picks: each epoch's rows in slots ``0, 1, ...`` as they come, as many slots as the
    fullest epoch has rows (the slot ids mean nothing from one epoch to the next).
    """
    times = sorted({r.time_ns for r in rows})
    epoch_of = {t: i for i, t in enumerate(times)}
    if untracked:
        filled = dict.fromkeys(times, 0)  # slots dealt so far in each epoch
        ids = np.arange(max(Counter(r.time_ns for r in rows).values()), dtype=np.int64)
    else:
        ids = np.array(sorted({r.block_id for r in rows if r.block_id is not None}), np.int64)
        block_of = {int(b): i for i, b in enumerate(ids)}
    positions = np.full((len(times), len(ids), len(rows[0].coords)), np.nan)
    with_sigma = any(r.sigma is not None for r in rows)
    sigma = np.full((len(times), len(ids)), np.nan) if with_sigma else None
    seen: dict[tuple[int, int | None], _Row] = {}
    for row in rows:
        if untracked:
            b = filled[row.time_ns]
            filled[row.time_ns] += 1
        else:
            first = seen.setdefault((row.time_ns, row.block_id), row)
            if first is not row:
                problems.append(
                    PickProblem(
                        row.file,
                        row.line,
                        names["block_id"],
                        f"block {row.block_id} at {format_instant(row.time_ns)} is picked "
                        f"twice (first at {first.file}:{first.line})",
                    )
                )
                continue
            assert row.block_id is not None  # tracked picks: every row has one
            b = block_of[row.block_id]
        e = epoch_of[row.time_ns]
        positions[e, b] = row.coords
        if sigma is not None and row.sigma is not None:
            sigma[e, b] = row.sigma
    return _Arrays(
        times=np.array(times, dtype=np.int64).astype("datetime64[ns]"),
        block_ids=ids,
        positions=positions,
        sigma=sigma,
        events=_epoch_events(rows, times, names, problems),
    )


def _epoch_events(
    rows: list[_Row], times: list[int], names: Mapping[str, str], problems: list[PickProblem]
) -> npt.NDArray[np.int64] | None:
    """Each epoch's event: on every row or none, the same on the rows of one epoch."""
    if not any(r.event is not None for r in rows):
        return None
    event_of: dict[int, _Row] = {}
    before = len(problems)
    for row in rows:
        same = event_of.setdefault(row.time_ns, row)
        if row.event is None:
            problems.append(
                PickProblem(
                    row.file,
                    row.line,
                    names["event"],
                    "is empty: give every row its epoch's event, or no row one",
                )
            )
        elif same.event is not None and same.event != row.event:
            problems.append(
                PickProblem(
                    row.file,
                    row.line,
                    names["event"],
                    f"{row.event} differs from the event {same.event} given to the same "
                    f"epoch at {same.file}:{same.line}",
                )
            )
    if len(problems) != before:
        return None
    return np.array([event_of[t].event for t in times], dtype=np.int64)


def picks_rows(survey: Survey) -> Iterable[list[str]]:
    """The header and the rows of a survey's picks: one row per detected block per epoch.

    What a picks file cannot hold is not written: an undetected block (no
    row), a block's ``sigma`` where the block was not detected, the site id,
    ``position_sigma``, the opening, ground truth and attributes (given to
    :func:`read_picks` as options instead).
    """
    # An untracked survey's slots are no identities: its picks have no block_id column
    # (read them back with read_picks(..., untracked=True)).
    tracked = survey.block_tracking == "tracked"
    fields = ["time", *(["block_id"] if tracked else []), *"xyz"[: survey.dims]]
    if survey.sigma is not None:
        fields.append("sigma")
    if survey.events is not None:
        fields.append("event")
    yield fields
    ns = survey.times.astype("datetime64[ns]").astype(np.int64)
    detected = np.asarray(~np.isnan(survey.positions).all(axis=2), dtype=bool)
    for e in range(survey.n_epochs):
        when = format_instant(int(ns[e]))
        for b in np.nonzero(detected[e])[0]:
            # repr is the shortest text that reads back to the same float
            row = [when, *([str(int(survey.block_ids[b]))] if tracked else [])]
            row += [repr(float(v)) for v in survey.positions[e, b]]
            if survey.sigma is not None:
                value = survey.sigma[e, b]
                row.append("" if np.isnan(value) else repr(float(value)))
            if survey.events is not None:
                row.append(str(int(survey.events[e])))
            yield row


def write_picks(survey: Survey, path: str | os.PathLike[str]) -> Path:
    """Write a survey's picks as CSV (:func:`picks_rows`), atomically."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", newline="", encoding="utf-8") as handle:
            csv.writer(handle).writerows(picks_rows(survey))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
