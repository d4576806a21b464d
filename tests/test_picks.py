"""Block picks in CSV (gprwarn.picks) and ``gprwarn convert``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gprwarn.cli import main
from gprwarn.exceptions import PicksError
from gprwarn.picks import (
    TimeUnits,
    format_instant,
    parse_instant,
    read_picks,
    to_metres,
    write_picks,
)
from gprwarn.survey import Opening, Survey, read_survey, write_survey
from tests.cf_check import cf_findings
from tests.monitor_sites import site_survey

HEADER = "time,block_id,x,y\n"


def _csv(tmp_path: Path, text: str, name: str = "picks.csv") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _run(*args: str):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def _problems(paths, **options) -> list[str]:
    with pytest.raises(PicksError) as caught:
        read_picks(paths, site_id=options.pop("site_id", "s"), **options)
    return [str(p) for p in caught.value.problems]


# ---------------------------------------------------------------- times


@pytest.mark.parametrize(
    ("text", "utc"),
    [
        ("2026-03-01T10:15:00+01:00", "2026-03-01T09:15:00"),
        ("2026-03-01T10:15:00Z", "2026-03-01T10:15:00"),
        ("2026-03-01t10:15:00z", "2026-03-01T10:15:00"),
        ("2026-03-01 04:45:00-05:30", "2026-03-01T10:15:00"),
        ("2026-03-01T15:45+0530", "2026-03-01T10:15:00"),
        ("2026-03-01T12:15:00+02", "2026-03-01T10:15:00"),
        ("2026-03-01T00:30:00+01:00", "2026-02-28T23:30:00"),  # the day before, in UTC
        ("2026-03-01T10:15:00.123456789Z", "2026-03-01T10:15:00.123456789"),
        ("2026-03-01T10:15:00,5+00:00", "2026-03-01T10:15:00.5"),
        ("1969-12-31T23:59:59.25Z", "1969-12-31T23:59:59.25"),
    ],
)
def test_instants_with_an_offset_are_converted_to_utc(text, utc):
    assert parse_instant(text) == np.datetime64(utc, "ns").astype(np.int64)


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("2026-03-01T10:15:00", "UTC offset"),  # a clock reading, not an instant
        ("2026-03-01", "UTC offset"),
        ("01/03/2026 10:15+01:00", "ISO 8601"),
        ("2026-02-30T10:15:00Z", "not a valid instant"),
        ("2026-03-01T10:15:00.1234567891Z", "finer than a nanosecond"),
    ],
)
def test_instants_that_are_not_refused(text, words):
    with pytest.raises(ValueError, match=words):
        parse_instant(text)


@given(st.integers(np.iinfo(np.int64).min + 1, np.iinfo(np.int64).max))
def test_formatted_instants_read_back(ns):
    assert parse_instant(format_instant(ns)) == ns


def test_numeric_times_count_units_from_their_origin():
    days = TimeUnits.parse("days since 2026-01-01T00:00:00+02:00")
    origin = np.datetime64("2025-12-31T22:00", "ns").astype(np.int64)
    assert days.to_ns("0") == origin
    assert days.to_ns("1.5") == origin + 36 * 3600 * 10**9
    assert days.to_ns("-1") == origin - 86400 * 10**9
    seconds = TimeUnits.parse("second since 1970-01-01T00:00Z")  # singular accepted
    assert seconds.to_ns("1772323200.000000001") == 1772323200 * 10**9 + 1
    with pytest.raises(ValueError, match="whole number of nanoseconds"):
        seconds.to_ns("0.0000000001")
    with pytest.raises(ValueError, match="unknown time unit"):
        TimeUnits.parse("fortnights since 2026-01-01T00:00Z")
    with pytest.raises(ValueError, match="UTC offset"):
        TimeUnits.parse("days since 2026-01-01")


def test_numeric_times_in_a_file(tmp_path):
    path = _csv(tmp_path, HEADER + "0,1,0,0\n0.5,1,1,0\n")
    survey = read_picks([path], site_id="s", time_units="hours since 2026-01-01T00:00:00Z")
    assert list(survey.times) == [
        np.datetime64("2026-01-01T00:00", "ns"),
        np.datetime64("2026-01-01T00:30", "ns"),
    ]
    # An ISO time where numbers were announced names its cell.
    path = _csv(tmp_path, HEADER + "2026-01-01T00:00Z,1,0,0\n")
    (problem,) = _problems([path], time_units="hours since 2026-01-01T00:00:00Z")
    assert problem == f"{path}:2: time: '2026-01-01T00:00Z' is not a number"


# ---------------------------------------------------------------- units


def test_lengths_are_converted_to_metres(tmp_path):
    path = _csv(tmp_path, "time,block_id,x,y,sigma\n2026-01-01T00:00Z,1,1234,-5,20\n")
    # Expected metres worked out by hand: 1234 mm = 1.234 m, 12 ft = 3.6576 m.
    for units, x, y, sigma in [
        ("m", 1234.0, -5.0, 20.0),
        ("mm", 1.234, -0.005, 0.02),
        ("cm", 12.34, -0.05, 0.2),
        ("ft", 376.1232, -1.524, 6.096),
    ]:
        survey = read_picks([path], site_id="s", units=units)
        assert survey.positions[0, 0].tolist() == [x, y]
        assert survey.sigma is not None and survey.sigma[0, 0] == sigma
    assert to_metres(20.0, "mm") == 0.02
    assert to_metres(12.0, "ft") == 3.6576


def test_convert_takes_every_length_in_the_units(tmp_path):
    path = _csv(tmp_path, HEADER + "2026-01-01T00:00Z,1,0,0\n")
    out = tmp_path / "s.nc"
    result = _run(
        "convert", str(path), "-o", str(out), "--site-id", "s", "--units", "cm",
        "--position-sigma", "2", "--tunnel-center", "100", "-50", "--tunnel-size", "2059", "1749",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    survey = read_survey(out)
    assert survey.position_sigma == 0.02
    assert survey.opening == Opening(1.0, -0.5, 20.59, 17.49)


# ---------------------------------------------------------------- bad rows


def test_every_bad_cell_is_named_by_file_line_and_column(tmp_path):
    good = _csv(tmp_path, HEADER + "2026-01-01T00:00Z,1,0,0\n", "good.csv")
    bad = _csv(
        tmp_path,
        "time,block_id,x,y,sigma,event\n"
        "2026-01-01T00:00Z,1,0,0,,0\n"  # line 2: fine (sigma unknown)
        "2026-01-01T00:00,2,0,0,,0\n"  # 3: no offset
        "2026-01-01T00:00Z,two,0,0,,0\n"  # 4
        "2026-01-01T00:00Z,3,1e400,0,,0\n"  # 5: overflows
        "2026-01-01T00:00Z,4,nan,0,,0\n"  # 6
        "2026-01-01T00:00Z,5,0,,,0\n"  # 7
        "2026-01-01T00:00Z,6,0,0,0,0\n"  # 8: sigma 0 is not an uncertainty
        "2026-01-01T00:00Z,7,0,0,,1.5\n"  # 9
        "\n"  # 10: a blank line is skipped
        "2026-01-01T00:00Z,8\n",  # 11: a short row
        "bad.csv",
    )
    problems = _problems([good, bad])
    assert problems == [
        f"{bad}:3: time: '2026-01-01T00:00' is not an ISO 8601 instant with its UTC offset "
        "(e.g. 2026-03-01T10:15:00+01:00 or 2026-03-01T09:15:00Z)",
        f"{bad}:4: block_id: 'two' is not an integer",
        f"{bad}:5: x: '1e400' is beyond the range of a float",
        f"{bad}:6: x: 'nan' is not a finite number",
        f"{bad}:7: y: is empty: a row is a detection (give no row for an undetected block)",
        f"{bad}:8: sigma: '0' is not positive (leave it empty for unknown)",
        f"{bad}:9: event: '1.5' is not an integer",
        f"{bad}:11: x: is empty: a row is a detection (give no row for an undetected block)",
        f"{bad}:11: y: is empty: a row is a detection (give no row for an undetected block)",
    ]


def test_consistency_across_rows_and_files(tmp_path):
    a = _csv(
        tmp_path,
        "time,block_id,x,y,event\n2026-01-01T00:00Z,1,0,0,0\n2026-01-01T01:00+01:00,2,0,0,1\n",
        "a.csv",
    )
    b = _csv(tmp_path, "time,block_id,x,y,event\n2026-01-01T00:00:00Z,1,5,5,0\n", "b.csv")
    problems = _problems([a, b])
    assert problems == [
        f"{a}:3: event: 1 differs from the event 0 given to the same epoch at {a}:2",
        f"{b}:2: block_id: block 1 at 2026-01-01T00:00:00Z is picked twice (first at {a}:2)",
    ]
    no_event = _csv(tmp_path, "time,block_id,x,y,event\n2026-01-01T00:00Z,9,0,0,\n", "c.csv")
    assert _problems([a, no_event]) == [
        f"{a}:3: event: 1 differs from the event 0 given to the same epoch at {a}:2",
        f"{no_event}:2: event: is empty: give every row its epoch's event, or no row one",
    ]
    three_d = _csv(tmp_path, "time,block_id,x,y,z\n2026-01-02T00:00Z,1,0,0,0\n", "d.csv")
    assert _problems([a, three_d]) == [f"{three_d}:1: z: a z column, where {a} has none"]


def test_headers(tmp_path):
    missing = _csv(tmp_path, "time,block,x,y\n2026-01-01T00:00Z,1,0,0\n")
    (problem,) = _problems([missing])
    assert problem.startswith(f"{missing}:1: block_id: required column is missing")
    twice = _csv(tmp_path, "time,block_id,x,x,y\n2026-01-01T00:00Z,1,0,0,0\n")
    assert _problems([twice]) == [f"{twice}:1: x: column appears more than once"]
    empty = _csv(tmp_path, HEADER)
    assert _problems([empty]) == [f"{empty}:1: (file): no picks (no data rows)"]
    assert _problems([tmp_path / "nope.csv"]) == [
        f"{tmp_path / 'nope.csv'}:0: (file): No such file or directory"
    ]
    binary = tmp_path / "b.csv"
    binary.write_bytes(b"time,block_id,x,y\n\xff\xfe\n")
    (problem,) = _problems([binary])
    assert problem.startswith(f"{binary}:0: (file): not UTF-8 text")
    quoted = _csv(tmp_path, HEADER + '2026-01-01T00:00Z,1,"0,0\n')
    (problem,) = _problems([quoted])
    assert problem.startswith(f"{quoted}:2: (file): not CSV: ")
    # A spreadsheet's byte-order mark and spaces around names are not part of the names.
    bom = tmp_path / "bom.csv"
    bom.write_bytes("\ufefftime , block_id,x,y\n2026-01-01T00:00Z, 7 ,1.5,2\n".encode())
    survey = read_picks([bom], site_id="s")
    assert survey.block_ids.tolist() == [7] and survey.positions[0, 0].tolist() == [1.5, 2.0]


def test_columns_are_renamed(tmp_path):
    path = _csv(
        tmp_path,
        "Date,Block,E,N,Elev,Unc,Blast,comment\n"
        "2026-01-01T00:00Z,1,1,2,3,0.1,0,first\n2026-01-02T00:00Z,1,1,2,2.5,,1,\n",
    )
    names = {"time": "Date", "block_id": "Block", "x": "E", "y": "N"}
    names.update(z="Elev", sigma="Unc", event="Blast")
    survey = read_picks([path], site_id="s", columns=names)
    assert survey.positions.tolist() == [[[1.0, 2.0, 3.0]], [[1.0, 2.0, 2.5]]]
    assert survey.sigma is not None and survey.sigma[0, 0] == 0.1 and np.isnan(survey.sigma[1, 0])
    assert survey.events is not None and survey.events.tolist() == [0, 1]
    # A column asked for by name must be there, optional field or not.
    (problem,) = _problems([path], columns={**names, "z": "Height"})
    assert problem.startswith(f"{path}:1: Height: required column is missing")


def test_site_id_is_checked_as_a_survey_file_checks_it(tmp_path):
    path = _csv(tmp_path, HEADER + "2026-01-01T00:00Z,1,0,0\n")
    (problem,) = _problems([path], site_id="a|b")
    assert problem.startswith("(option):0: --site-id: must not contain '|'")


def test_a_file_with_one_bad_row_is_refused_whole(tmp_path):
    rows = "".join(f"2026-01-01T00:00Z,{i},{i},0\n" for i in range(50))
    path = _csv(tmp_path, HEADER + rows + "2026-01-01T00:00Z,50,x,0\n")
    out = tmp_path / "s.nc"
    out.write_bytes(b"the previous file")
    result = _run("convert", str(path), "-o", str(out), "--site-id", "s")
    assert result.exit_code == 1
    assert result.output.splitlines() == [
        f"gprwarn convert: {path}:52: x: 'x' is not a number",
        f"gprwarn convert: nothing written to {out}",
    ]
    assert out.read_bytes() == b"the previous file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["picks.csv", "s.nc"]


def test_convert_usage_errors(tmp_path):
    path = _csv(tmp_path, HEADER + "2026-01-01T00:00Z,1,0,0\n")
    base = ("convert", str(path), "-o", str(tmp_path / "s.nc"), "--site-id", "s")
    for extra, words in [
        (("--column", "colour=C"), "FIELD=NAME"),
        (("--time-units", "days since yesterday"), "UTC offset"),
        (("--tunnel-center", "0", "0"), "together"),
        (("--units", "in"), "'in' is not one of"),
        (("--position-sigma", "0"), "0"),
    ]:
        result = _run(*base, *extra)
        assert result.exit_code == 2 and words in result.output, (extra, result.output)
    assert not (tmp_path / "s.nc").exists()


# ---------------------------------------------------------------- round trip


@st.composite
def surveys(draw) -> Survey:
    """Surveys a picks file can hold: every block detected in some epoch (it has a row)."""
    n_epochs = draw(st.integers(1, 4))
    n_blocks = draw(st.integers(1, 6))
    dims = draw(st.sampled_from([2, 3]))
    step = draw(st.sampled_from([1, 1_000, 10**9, 86_400 * 10**9]))
    span = (2**62) // step
    offsets = draw(
        st.lists(st.integers(-span, span), min_size=n_epochs, max_size=n_epochs, unique=True)
    )
    times = np.sort(np.array(offsets, dtype=np.int64) * step).astype("datetime64[ns]")
    big = 2**63 - 1
    ids = draw(st.lists(st.integers(-big, big), min_size=n_blocks, max_size=n_blocks, unique=True))
    finite = st.floats(allow_nan=False, allow_infinity=False)
    size = n_epochs * n_blocks
    positions = np.array(
        draw(st.lists(finite, min_size=size * dims, max_size=size * dims)), dtype=float
    ).reshape(n_epochs, n_blocks, dims)
    missing = np.array(draw(st.lists(st.booleans(), min_size=size, max_size=size)))
    missing = missing.reshape(n_epochs, n_blocks)
    missing[np.arange(n_epochs), np.arange(n_epochs) % n_blocks] = False  # no empty epoch
    missing[np.arange(n_blocks) % n_epochs, np.arange(n_blocks)] = False  # no block without a row
    positions[missing] = np.nan
    sigma = None
    if draw(st.booleans()):
        positive = st.floats(min_value=0, exclude_min=True, allow_infinity=False)
        sigma = np.array(
            draw(st.lists(st.none() | positive, min_size=size, max_size=size)), dtype=float
        ).reshape(n_epochs, n_blocks)
        sigma[missing] = np.nan  # a picks file has no row to hold it
    events = None
    if draw(st.booleans()):
        events = np.array(
            draw(st.lists(st.integers(-(2**31), 2**31 - 1), min_size=n_epochs, max_size=n_epochs))
        )
    return Survey(
        site_id=draw(st.text(st.characters(categories=("L", "N")), min_size=1, max_size=12)),
        times=times,
        block_ids=np.sort(np.array(ids, dtype=np.int64)),
        positions=positions,
        sigma=sigma,
        position_sigma=draw(st.none() | st.floats(0, 1, exclude_min=True)),
        events=events,
        opening=Opening(1.0, 2.0, 20.0, 17.0) if draw(st.booleans()) else None,
    )


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(survey=surveys())
def test_survey_to_csv_to_survey_is_exact(tmp_path, survey):
    """Epochs sorted by time and blocks by id: the order a picks file is read in."""
    path = write_picks(survey, tmp_path / "picks.csv")
    back = read_picks(
        [path],
        site_id=survey.site_id,
        position_sigma=survey.position_sigma,
        opening=survey.opening,
    )
    assert back.site_id == survey.site_id
    np.testing.assert_array_equal(back.times, survey.times)
    np.testing.assert_array_equal(back.block_ids, survey.block_ids)
    np.testing.assert_array_equal(back.positions, survey.positions)  # NaN == NaN here
    assert back.position_sigma == survey.position_sigma and back.opening == survey.opening
    if survey.sigma is None or np.isnan(survey.sigma).all():
        assert back.sigma is None
    else:
        np.testing.assert_array_equal(back.sigma, survey.sigma)
    if survey.events is None:
        assert back.events is None
    else:
        np.testing.assert_array_equal(back.events, survey.events)
    # The digests that keep a re-ingest idempotent see nothing of the trip.
    if survey.sigma is None or not np.isnan(survey.sigma).all():
        assert [back.epoch_digest(i) for i in range(back.n_epochs)] == [
            survey.epoch_digest(i) for i in range(survey.n_epochs)
        ]


def test_a_survey_file_through_csv_gives_the_same_epochs(tmp_path):
    survey = site_survey(site_id="csv-site", convergence=[0.0, 0.1, 0.3], missing=0.1)
    nc = write_survey(survey, tmp_path / "orig.nc")
    write_picks(read_survey(nc), tmp_path / "picks.csv")
    o = survey.opening
    assert o is not None
    result = _run(
        "convert", str(tmp_path / "picks.csv"), "-o", str(tmp_path / "back.nc"),
        "--site-id", "csv-site", "--position-sigma", "0.02",
        "--tunnel-center", repr(o.center_x), repr(o.center_y),
        "--tunnel-size", repr(o.width), repr(o.height),
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    expected = f"wrote {tmp_path / 'back.nc'}: site csv-site, 3 epochs, {survey.n_blocks} blocks\n"
    assert result.output == expected
    back = read_survey(tmp_path / "back.nc")
    assert [back.epoch_digest(i) for i in range(3)] == [survey.epoch_digest(i) for i in range(3)]


# ---------------------------------------------------------------- untracked picks


def test_untracked_picks_need_no_block_id_and_read_none_given(tmp_path):
    rows = (
        "time,block_id,x,y,event\n"
        "2026-01-01T00:00Z,7,0,0,0\n"
        "2026-01-01T00:00Z,7,5,5,0\n"  # the same label twice in one survey: two blocks
        "2026-01-02T00:00Z,3,1,1,1\n"
    )
    survey = read_picks([_csv(tmp_path, rows)], site_id="s", untracked=True)
    assert survey.block_tracking == "none"
    np.testing.assert_array_equal(survey.block_ids, [0, 1])  # slots, as many as the fullest epoch
    np.testing.assert_array_equal(survey.positions[0], [[0.0, 0.0], [5.0, 5.0]])
    np.testing.assert_array_equal(survey.positions[1], [[1.0, 1.0], [np.nan, np.nan]])
    np.testing.assert_array_equal(survey.events, [0, 1])
    # without block identities no block_id column is needed, with them it is
    bare = _csv(tmp_path, "time,x,y\n2026-01-01T00:00Z,0,0\n", "bare.csv")
    assert read_picks([bare], site_id="s", untracked=True).n_blocks == 1
    (problem,) = _problems([bare])
    assert problem.startswith(f"{bare}:1: block_id: required column is missing")
    assert problem.endswith("(picks without block identities: --untracked)")
    # the other rules hold as for tracked picks
    mixed = _csv(tmp_path, "time,x,y,event\n2026-01-01T00:00Z,0,0,0\n2026-01-01T00:00Z,1,1,1\n")
    assert _problems([mixed], untracked=True) == [
        f"{mixed}:3: event: 1 differs from the event 0 given to the same epoch at {mixed}:2"
    ]


@pytest.mark.parametrize("seed", [3, 4])
def test_an_untracked_survey_through_csv_is_exact(tmp_path, seed):
    """synth's untracked copy of a gappy site, out to picks and back: the same slots."""
    from synth.untracked import without_identities

    survey = without_identities(site_survey(convergence=[0.0, 0.2, 0.6], missing=0.1), seed)
    path = write_picks(survey, tmp_path / "u.csv")
    assert path.read_text().splitlines()[0] == "time,x,y,event"  # slots are no identities
    back = read_picks(
        [path],
        site_id=survey.site_id,
        position_sigma=survey.position_sigma,
        opening=survey.opening,
        untracked=True,
    )
    assert back.block_tracking == "none"
    np.testing.assert_array_equal(back.positions, survey.positions)
    np.testing.assert_array_equal(back.block_ids, survey.block_ids)
    assert [back.epoch_digest(i) for i in range(3)] == [survey.epoch_digest(i) for i in range(3)]


def test_convert_untracked_makes_an_untracked_site(tmp_path):
    from synth.untracked import without_identities

    survey = without_identities(site_survey(site_id="u-csv", convergence=[0.0, 0.0, 0.0]), 1)
    write_picks(survey, tmp_path / "u.csv")
    out = tmp_path / "u.nc"
    args = ["convert", str(tmp_path / "u.csv"), "-o", str(out), "--site-id", "u-csv"]
    refused = CliRunner().invoke(main, args)
    assert refused.exit_code == 1 and "--untracked" in refused.output and not out.exists()
    result = _run(*args, "--untracked", "--position-sigma", "0.02")
    assert result.exit_code == 0, result.output
    assert read_survey(out).block_tracking == "none"
    assert _run("validate", str(out)).exit_code == 0
    db = str(tmp_path / "db.sqlite")
    assert _run("ingest", "--db", db, str(out)).exit_code == 0
    (site,) = json.loads(_run("status", "--db", db, "--json").output)
    assert site["block_tracking"] == "none"


# ---------------------------------------------------------------- validate and ingest


def _ring_picks(tmp_path: Path) -> Path:
    """A hand-made picks file in mm with local times: 12 blocks on a 14 m ring, 2 epochs."""
    angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    lines = ["time,block_id,x,y,event"]
    for when, event, radius in (
        ("2026-05-04T08:00:00+02:00", 0, 14_000),
        ("2026-05-05T08:00:00+02:00", 1, 13_950),
    ):
        for i, a in enumerate(angles):
            lines.append(
                f"{when},{i + 1},{radius * np.cos(a):.1f},{radius * np.sin(a):.1f},{event}"
            )
    return _csv(tmp_path, "\n".join(lines) + "\n")


def test_a_converted_file_is_valid_and_ingested(tmp_path):
    path = _ring_picks(tmp_path)
    out = tmp_path / "ring.nc"
    result = _run(
        "convert", str(path), "-o", str(out), "--site-id", "ring-csv", "--units", "mm",
        "--position-sigma", "20", "--tunnel-center", "0", "0", "--tunnel-size", "20000", "20000",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    survey = read_survey(out)
    assert survey.times.tolist() == [
        np.datetime64("2026-05-04T06:00", "ns").astype(int),
        np.datetime64("2026-05-05T06:00", "ns").astype(int),
    ]
    assert survey.positions[0, 0].tolist() == [14.0, 0.0]
    validated = _run("validate", "--region-size", "12", str(out))
    assert validated.exit_code == 0 and validated.output == f"OK {out}\n", validated.output
    db = str(tmp_path / "db.sqlite")
    ingested = _run("ingest", "--db", db, "--region-size", "12", str(out))
    assert ingested.exit_code == 0, ingested.output
    status = json.loads(_run("status", "--db", db, "--json").output)
    (site,) = status
    assert site["site_id"] == "ring-csv"
    assert site["latest_epoch"].startswith("2026-05-05T06:00")


def test_a_converted_file_is_cf_1_8(tmp_path):
    path = _csv(
        tmp_path,
        "time,block_id,x,y,z,sigma,event\n"
        "2026-05-04T08:00:00+02:00,1,0,0,0,0.02,0\n2026-05-04T08:00:00+02:00,2,5,0,0,,0\n"
        "2026-05-05T08:00:00.5+02:00,1,0,0.1,0,0.02,1\n",
    )
    out = tmp_path / "s.nc"
    result = _run(
        "convert", str(path), "-o", str(out), "--site-id", "s", "--position-sigma", "0.02"
    )
    assert result.exit_code == 0, result.output
    assert cf_findings(out) == {"high": [], "medium": [], "low": []}


def test_ingest_names_a_csv_for_what_it_is(tmp_path):
    path = _ring_picks(tmp_path)
    result = _run("ingest", "--db", str(tmp_path / "db.sqlite"), str(path))
    assert result.exit_code == 1
    assert "a CSV file, not a survey: convert block picks first (gprwarn convert)" in (
        result.output
    )
