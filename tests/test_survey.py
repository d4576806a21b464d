"""Survey files: the contract, the reader, the writer, ``gprwarn validate``."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gprwarn.cli import main
from gprwarn.survey import Opening, Survey, SurveyError, read_survey, validate_survey, write_survey
from tests.cf_check import cf_findings, undocumented

DATA = Path(__file__).parent / "data"
GOOD = sorted((DATA / "good").glob("*.nc"))

#: broken file -> (variable named, words of the rule named). Made by tests/data/make_corpus.py.
EXPECTED_BREACH = {
    "missing_site_id.nc": ("site_id", "is required"),
    "empty_site_id.nc": ("site_id", "non-empty string"),
    "missing_time.nc": ("time", "is required"),
    "missing_block_id.nc": ("block_id", "is required"),
    "missing_x.nc": ("x", "is required"),
    "missing_y.nc": ("y", "is required"),
    "wrong_dims_x.nc": ("x", "must have dims ('block', 'time') or ('time', 'block')"),
    "wrong_units_x.nc": ("x", "units must be 'm'"),
    "duplicate_block_id.nc": ("block_id", "unique"),
    "float_block_id.nc": ("block_id", "integer"),
    "nonfinite_time.nc": ("time", "finite"),
    "duplicate_time.nc": ("time", "unique"),
    "unknown_time_units.nc": ("time", "not CF time units"),
    "time_units_not_time.nc": ("time", "CF time units"),
    "all_nan_epoch.nc": ("x", "all NaN"),
    "half_nan_block.nc": ("x/y", "NaN in every coordinate or none"),
    # Issue 13: 0 is refused as well, so the rule now says "positive".
    "negative_position_sigma.nc": ("position_sigma", "finite and positive"),
    "partial_opening.nc": ("tunnel_*", "or none"),
    "not_netcdf.nc": ("(file)", "not a readable netCDF file"),
    "truncated.nc": ("(file)", "not a readable netCDF file"),
}


def test_corpus_covers_every_broken_file():
    on_disk = {p.name for p in (DATA / "broken").glob("*.nc")}
    assert on_disk == set(EXPECTED_BREACH)


@pytest.mark.parametrize("name", sorted(EXPECTED_BREACH))
def test_each_breach_is_named(name):
    path = DATA / "broken" / name
    variable, words = EXPECTED_BREACH[name]
    with pytest.raises(SurveyError) as caught:
        read_survey(path)
    violations = caught.value.violations
    assert len(violations) == 1, violations  # each file breaks exactly one rule
    (violation,) = violations
    assert violation.file == str(path)
    assert violation.variable == variable
    assert words in violation.rule
    assert str(path) in str(caught.value) and variable in str(caught.value)


def test_several_breaches_are_all_reported(tmp_path):
    import netCDF4

    path = tmp_path / "many.nc"
    with netCDF4.Dataset(path, "w") as nc:
        nc.createDimension("time", 1)
        nc.createDimension("block", 2)
        b = nc.createVariable("block_id", "i4", ("block",))
        b[:] = [7, 7]
    variables = {v.variable for v in validate_survey(path)}
    assert {"site_id", "time", "block_id", "x", "y"} <= variables


def test_missing_file_is_named(tmp_path):
    path = tmp_path / "nowhere.nc"
    (violation,) = validate_survey(path)
    assert violation.file == str(path) and "does not exist" in violation.rule


@pytest.mark.parametrize("path", GOOD, ids=lambda p: p.name)
def test_good_files_read(path):
    survey = read_survey(path)
    assert survey.n_epochs >= 1 and survey.n_blocks >= 1
    assert survey.positions.dtype == np.float64
    assert np.isfinite(survey.times.astype(np.int64)).all()
    assert validate_survey(path) == []


def test_ring_file_content():
    survey = read_survey(DATA / "good" / "ring.nc")
    assert survey.site_id == "ring-test"
    assert survey.positions.shape == (3, 42, 2)
    assert survey.opening == Opening(0.0, 0.0, 20.59, 17.49)
    assert survey.position_sigma == 0.02
    np.testing.assert_array_equal(survey.events, [0, 1, 2])
    np.testing.assert_array_equal(np.diff(survey.times), np.timedelta64(86_400, "s"))
    # The opening closes by 0.2 m an epoch: the mean radius says so, independent of the writer.
    radii = np.linalg.norm(survey.positions, axis=-1).mean(axis=1)
    np.testing.assert_allclose(np.diff(radii), -0.2, atol=0.02)


def test_opening_may_sit_at_negative_coordinates(tmp_path):
    # A site-local frame can put the opening anywhere; only its size must be positive.
    opening = Opening(-35.0, -12.5, 20.59, 17.49)
    back = read_survey(write_survey(_survey(opening=opening), tmp_path / "s.nc"))
    assert back.opening == opening


def test_opening_size_must_be_positive(tmp_path):
    path = write_survey(_survey(opening=Opening(0.0, 0.0, 0.0, 17.49)), tmp_path / "s.nc")
    (violation,) = validate_survey(path)
    assert violation.variable == "tunnel_width" and "positive" in violation.rule


def test_three_d_file_has_z():
    survey = read_survey(DATA / "good" / "three_d.nc")
    assert survey.dims == 3


def test_reader_closes_the_file(tmp_path):
    path = write_survey(_survey(), tmp_path / "s.nc")
    read_survey(path)
    fds = Path("/proc/self/fd")
    if not fds.exists():
        pytest.skip("needs /proc to list open files")
    open_targets = {os.path.realpath(fd) for fd in fds.iterdir() if fd.is_symlink()}
    assert os.path.realpath(path) not in open_targets


def _survey(**changes) -> Survey:
    rng = np.random.default_rng(1)
    base = dict(
        site_id="s1",
        times=np.array(["2026-03-01T00:00", "2026-03-02T06:30"], dtype="datetime64[ns]"),
        block_ids=np.array([5, 9, 2]),
        positions=rng.normal(size=(2, 3, 2)) + 1e6,
        position_sigma=0.02,
    )
    base.update(changes)
    return Survey(**base)


def test_huge_offsets_survive_exactly(tmp_path):
    survey = _survey()
    back = read_survey(write_survey(survey, tmp_path / "s.nc"))
    np.testing.assert_array_equal(back.positions, survey.positions)


def test_write_is_atomic(tmp_path, monkeypatch):
    import xarray as xr

    path = write_survey(_survey(), tmp_path / "s.nc")
    before = path.read_bytes()

    def fail(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", fail)
    with pytest.raises(OSError, match="disk full"):
        write_survey(_survey(site_id="other"), path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.nc"]  # no temporary left behind


def test_written_file_respects_umask(tmp_path):
    old = os.umask(0o022)
    try:
        path = write_survey(_survey(), tmp_path / "s.nc")
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o644


def test_classic_refuses_what_it_cannot_hold(tmp_path):
    with pytest.raises(ValueError, match="int32"):
        write_survey(_survey(block_ids=np.array([1, 2, 2**40])), tmp_path / "c.nc", classic=True)
    # Microseconds from midnight pass int32's 2**31 after 35 min 47.48 s.
    fine = _survey(
        times=np.array(["2026-03-01T00:00:00.000001", "2026-03-01T00:36"], dtype="datetime64[ns]")
    )
    with pytest.raises(ValueError, match="int32"):
        write_survey(fine, tmp_path / "c.nc", classic=True)
    assert not (tmp_path / "c.nc").exists()


def test_times_are_int32_from_the_first_epochs_midnight(tmp_path):
    """CF-1.8 has no int64: a time that int32 holds is written int32, exactly."""
    import netCDF4

    cases = {
        # epochs -> (units, stored values), worked out by hand
        ("2026-03-01T10:00:00.5", "2026-03-02"): (
            "milliseconds since 2026-03-01",
            [36000500, 86400000],
        ),
        ("2040-06-01T00:00:01", "2100-01-01"): ("seconds since 2040-06-01", [1, 1880323200]),
        ("1969-12-31T23:59:59", "1970-01-01"): ("seconds since 1969-12-31", [86399, 86400]),
    }
    for epochs, (units, values) in cases.items():
        survey = _survey(times=np.array(epochs, dtype="datetime64[ns]"))
        for classic in (False, True):
            path = write_survey(survey, tmp_path / "t.nc", classic=classic)
            with netCDF4.Dataset(path) as nc:
                assert nc["time"].dtype == np.int32
                assert nc["time"].units == f"{units}T00:00:00Z"
                np.testing.assert_array_equal(nc["time"][:], values)
            np.testing.assert_array_equal(read_survey(path).times, survey.times)


def test_what_int32_cannot_hold_is_int64_since_1970(tmp_path):
    import netCDF4

    fine = _survey(
        times=np.array(["2026-03-01T00:00:00.000001", "2026-03-01T00:36"], dtype="datetime64[ns]")
    )
    path = write_survey(fine, tmp_path / "t.nc")
    with netCDF4.Dataset(path) as nc:
        assert nc["time"].dtype == np.int64
        assert nc["time"].units == "microseconds since 1970-01-01T00:00:00Z"
        assert int(nc["time"][0]) == 1772323200_000001
    np.testing.assert_array_equal(read_survey(path).times, fine.times)


def test_survey_checks_its_shapes():
    with pytest.raises(ValueError, match="shape"):
        _survey(positions=np.zeros((2, 4, 2)))
    with pytest.raises(ValueError, match="2 or 3 dims"):
        _survey(positions=np.zeros((2, 3, 4)))


def test_truth_names_must_say_truth(tmp_path):
    with pytest.raises(ValueError, match="truth_"):
        write_survey(_survey(truth={"crown": np.zeros(2)}), tmp_path / "s.nc")


# ---------------------------------------------------------------- properties


@st.composite
def surveys(draw) -> Survey:
    n_epochs = draw(st.integers(1, 4))
    n_blocks = draw(st.integers(1, 6))
    dims = draw(st.sampled_from([2, 3]))
    step = draw(st.sampled_from([1, 1_000, 1_000_000, 1_000_000_000]))  # ns .. s resolution
    offsets = draw(
        st.lists(st.integers(0, 10**6), min_size=n_epochs, max_size=n_epochs, unique=True)
    )
    times = np.datetime64("2026-01-01", "ns") + np.array(offsets, dtype=np.int64) * step
    ids = draw(
        st.lists(st.integers(-(2**40), 2**40), min_size=n_blocks, max_size=n_blocks, unique=True)
    )
    finite = st.floats(-1e7, 1e7, allow_nan=False, allow_infinity=False)
    flat = draw(
        st.lists(finite, min_size=n_epochs * n_blocks * dims, max_size=n_epochs * n_blocks * dims)
    )
    positions = np.array(flat, dtype=float).reshape(n_epochs, n_blocks, dims)
    missing = np.array(
        draw(st.lists(st.booleans(), min_size=n_epochs * n_blocks, max_size=n_epochs * n_blocks))
    ).reshape(n_epochs, n_blocks)
    missing[:, 0] = False  # no all-NaN epoch: that breaks the contract
    positions[missing] = np.nan
    with_sigma = draw(st.booleans())
    return Survey(
        site_id=draw(st.text(st.characters(categories=("L", "N")), min_size=1, max_size=12)),
        times=times,
        block_ids=np.array(ids, dtype=np.int64),
        positions=positions,
        sigma=np.full((n_epochs, n_blocks), 0.03) if with_sigma else None,
        position_sigma=draw(st.none() | st.floats(0, 1, exclude_min=True)),
        events=np.arange(n_epochs, dtype=np.int64) if draw(st.booleans()) else None,
        opening=Opening(1.0, 2.0, 20.0, 17.0) if draw(st.booleans()) else None,
        truth={"truth_state": np.arange(n_epochs)} if draw(st.booleans()) else {},
    )


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(survey=surveys())
def test_round_trip(tmp_path, survey):
    back = read_survey(write_survey(survey, tmp_path / "rt.nc"))
    assert back.site_id == survey.site_id
    np.testing.assert_array_equal(back.times, survey.times)
    np.testing.assert_array_equal(back.block_ids, survey.block_ids)
    np.testing.assert_array_equal(back.positions, survey.positions)  # NaN == NaN here
    assert back.position_sigma == survey.position_sigma
    assert back.opening == survey.opening
    for name, values in survey.truth.items():
        np.testing.assert_array_equal(back.truth[name], values)
    if survey.sigma is not None:
        np.testing.assert_array_equal(back.sigma, survey.sigma)
    if survey.events is not None:
        np.testing.assert_array_equal(back.events, survey.events)
    digests = [survey.epoch_digest(i) for i in range(survey.n_epochs)]
    assert [back.epoch_digest(i) for i in range(back.n_epochs)] == digests


@settings(max_examples=40, deadline=None)
@given(survey=surveys(), data=st.data())
def test_digest_sees_every_change(survey, data):
    epoch = data.draw(st.integers(0, survey.n_epochs - 1))
    positions = survey.positions.copy()
    finite = np.argwhere(np.isfinite(positions[epoch]))
    block, axis = finite[data.draw(st.integers(0, len(finite) - 1))]
    positions[epoch, block, axis] = np.nextafter(positions[epoch, block, axis], np.inf)
    moved = Survey(
        survey.site_id,
        survey.times,
        survey.block_ids,
        positions,
        survey.sigma,
        survey.position_sigma,
        survey.events,
    )
    same = Survey(
        survey.site_id,
        survey.times,
        survey.block_ids,
        survey.positions.copy(),
        survey.sigma,
        survey.position_sigma,
        survey.events,
    )
    assert moved.epoch_digest(epoch) != same.epoch_digest(epoch)
    assert same.epoch_digest(epoch) == Survey(
        survey.site_id,
        survey.times,
        survey.block_ids,
        survey.positions,
        survey.sigma,
        survey.position_sigma,
        survey.events,
    ).epoch_digest(epoch)


# ---------------------------------------------------------------- gprwarn validate


def test_validate_command_good():
    result = CliRunner().invoke(main, ["validate", *map(str, GOOD)])
    assert result.exit_code == 0, result.output
    assert result.output.count("OK ") == len(GOOD)


def test_validate_command_mixed():
    broken = DATA / "broken" / "duplicate_block_id.nc"
    result = CliRunner().invoke(main, ["validate", str(GOOD[0]), str(broken)])
    assert result.exit_code == 1
    assert f"OK {GOOD[0]}" in result.output
    assert f"INVALID {broken}: block_id:" in result.output


# ---------------------------------------------------------------- issue 13


def _plain(**changes):
    survey = Survey(
        site_id="s",
        times=np.array(["2026-01-01", "2026-01-02"], dtype="datetime64[ns]"),
        block_ids=np.arange(6),
        positions=np.array([[[np.cos(a) * 10, np.sin(a) * 10] for a in range(6)]] * 2),
        position_sigma=0.02,
        events=np.array([0, 1]),
    )
    return Survey(**{**survey.__dict__, **changes})


def test_a_zero_uncertainty_is_refused_not_read_as_missing(tmp_path):
    """0 would be "exact": a zero-width band, which the rules used to read as no sigma."""
    path = write_survey(_plain(position_sigma=0.0), tmp_path / "zero.nc")
    (violation,) = validate_survey(path)
    assert violation.variable == "position_sigma" and "positive" in violation.rule
    sigma = np.full((2, 6), 0.02)
    sigma[1, 3] = 0.0
    path = write_survey(_plain(position_sigma=None, sigma=sigma), tmp_path / "zero_sigma.nc")
    (violation,) = validate_survey(path)
    assert violation.variable == "sigma" and "positive" in violation.rule


def test_a_coordinate_beyond_any_on_earth_is_refused(tmp_path):
    """1e300 m once passed validate, and its square overflowed in the movement channel at
    ingest (a numpy warning on stderr, which cron mails); 1e7 m (a UTM northing) passes."""
    import netCDF4

    ok = write_survey(_plain(positions=_plain().positions + 1e7), tmp_path / "utm.nc")
    assert validate_survey(ok) == []
    path = write_survey(_plain(), tmp_path / "huge.nc")
    with netCDF4.Dataset(path, "a") as ds:
        x = ds["x"][:]
        x[2, 1] = 1e300  # (block, time): block 2 at epoch 1
        ds["x"][:] = x
    (violation,) = validate_survey(path)
    assert violation.variable == "x/y"
    assert "within 1e+09 m of the origin (epoch index 1, block index 2" in violation.rule
    result = CliRunner().invoke(main, ["ingest", "--db", str(tmp_path / "db.sqlite"), str(path)])
    assert result.exit_code == 1 and "x/y: positions must lie within" in result.output
    assert "RuntimeWarning" not in result.output


def test_every_breach_is_reported_at_once(tmp_path):
    """A bad site_id does not hide a bad position_sigma or a partial opening behind it."""
    import netCDF4

    path = write_survey(_plain(), tmp_path / "two.nc")
    with netCDF4.Dataset(path, "a") as nc:
        nc.delncattr("site_id")
        nc.position_sigma = -1.0
        nc.tunnel_width = 3.0
    variables = sorted(v.variable for v in validate_survey(path))
    assert variables == ["position_sigma", "site_id", "tunnel_*"]
    result = CliRunner().invoke(main, ["validate", str(path)])
    assert result.exit_code == 1
    lines = result.output.splitlines()
    assert len(lines) == 3 and all(line.startswith(f"INVALID {path}: ") for line in lines)


@pytest.mark.parametrize("site_id", ["tunnel|A", "tunnel=A", "tunnel\nA", "tunnel\rA"])
def test_a_site_id_that_breaks_plugin_output_is_refused(tmp_path, site_id):
    path = write_survey(_plain(site_id=site_id), tmp_path / "id.nc")
    (violation,) = validate_survey(path)
    assert violation.variable == "site_id" and "'|', '='" in violation.rule
    assert "\n" not in str(violation)  # the message itself stays one line


def test_validate_warns_without_position_uncertainty_and_still_exits_0(tmp_path):
    path = write_survey(_plain(position_sigma=None), tmp_path / "nosigma.nc")
    result = CliRunner().invoke(main, ["validate", str(path)])
    assert result.exit_code == 0, result.output
    warning = f"WARNING {path}: position_sigma: no position uncertainty"
    assert any(line.startswith(warning) for line in result.output.splitlines()), result.output
    assert "--position-sigma" in result.output and f"OK {path}" in result.output
    # A file that gives it is not warned about.
    good = CliRunner().invoke(main, ["validate", str(GOOD[0])])
    assert "WARNING" not in good.output


def test_validate_warns_on_millimetres_labelled_metres(tmp_path):
    ring = read_survey(DATA / "good" / "ring.nc")
    assert ring.opening is not None
    o = ring.opening
    in_mm = Survey(
        **{
            **ring.__dict__,
            "positions": ring.positions * 1000,
            "opening": Opening(o.center_x, o.center_y, o.width * 1000, o.height * 1000),
        }
    )
    path = write_survey(in_mm, tmp_path / "mm.nc")
    result = CliRunner().invoke(main, ["validate", str(path)])
    assert result.exit_code == 0, result.output
    warned = {line.split(": ")[1] for line in result.output.splitlines() if "WARNING" in line}
    assert warned == {"x/y", "tunnel_width", "tunnel_height"}, result.output
    assert "are the positions in metres?" in result.output


def test_the_format_doc_says_sigma_needs_units():
    doc = (Path(__file__).parent.parent / "docs" / "SURVEY_FORMAT.md").read_text()
    (row,) = [line for line in doc.splitlines() if line.startswith("| `sigma(block, time)`")]
    assert 'units = "m"' in row


# ---------------------------------------------------------------- format version 1


V1 = DATA / "v1"


@pytest.mark.parametrize("name", ["ring.nc", "classic.nc", "three_d.nc"])
def test_version_1_files_read_as_they_did(name):
    """Files of the (time, block) layout, int64 times since 1970, still read, to the same epochs.

    ``tests/data/v1`` keeps the files the version-1 writer made from the same
    surveys as ``tests/data/good``; the digests that make re-ingest
    idempotent must not see the layout.
    """
    old, new = read_survey(V1 / name), read_survey(DATA / "good" / name)
    assert old.site_id == new.site_id
    np.testing.assert_array_equal(old.times, new.times)
    np.testing.assert_array_equal(old.block_ids, new.block_ids)
    np.testing.assert_array_equal(old.positions, new.positions)
    assert [old.epoch_digest(i) for i in range(old.n_epochs)] == [
        new.epoch_digest(i) for i in range(new.n_epochs)
    ]
    assert set(old.truth) == set(new.truth)
    for key, values in old.truth.items():
        np.testing.assert_array_equal(new.truth[key], values)


# ---------------------------------------------------------------- CF conventions


@pytest.mark.parametrize("classic", [False, True])
def test_written_files_are_cf_1_8(tmp_path, classic):
    """compliance-checker --test=cf:1.8: no high finding, only the documented medium ones."""
    survey = _plain(
        sigma=np.full((2, 6), 0.03),
        opening=Opening(0.0, 0.0, 20.59, 17.49),
        truth={
            "truth_crown_displacement": np.array([0.0, 0.1]),
            "truth_max_displacement": np.array([0.0, 0.2]),
            "truth_broken_fraction": np.array([0.0, 0.01]),
            "truth_state": np.array([0, 1]),
        },
    )
    path = write_survey(survey, tmp_path / "s.nc", classic=classic)
    findings = cf_findings(path)
    assert undocumented(findings) == []
    # The documented finding is real, not a pattern that matches nothing.
    assert len(findings["medium"]) == 3, findings


def test_three_d_files_are_cf_1_8(tmp_path):
    flat = _plain()
    with_z = np.concatenate([flat.positions, np.ones((*flat.positions.shape[:2], 1))], axis=-1)
    survey = Survey(flat.site_id, flat.times, flat.block_ids, with_z)
    path = write_survey(survey, tmp_path / "z.nc")
    assert cf_findings(path) == {"high": [], "medium": [], "low": []}


def test_what_cf_1_8_cannot_hold_is_found(tmp_path):
    """64-bit block ids and times stay exact, and the checker says so: the check is live."""
    wide = _plain(block_ids=np.array([0, 1, 2, 3, 4, 2**40]))
    path = write_survey(wide, tmp_path / "wide.nc")
    assert cf_findings(path)["high"] == [
        "§2.2 Data Types: The variable block_id failed because the datatype is int64"
    ]


# ---------------------------------------------------------------- issue 20: untracked blocks


def _with_attr(path: Path, name: str, value: object) -> Path:
    import netCDF4

    with netCDF4.Dataset(path, "a") as ds:
        ds.setncattr(name, value)
    return path


def test_block_tracking_is_tracked_when_absent(tmp_path):
    survey = read_survey(write_survey(_plain(), tmp_path / "s.nc"))
    assert survey.block_tracking == "tracked" and survey.tracked
    assert "block_tracking" not in survey.attrs


def test_untracked_round_trip_with_epochs_of_different_sizes(tmp_path):
    positions = _plain().positions.copy()
    positions[1, 4:] = np.nan  # the second epoch holds fewer blocks: NaN slots
    path = write_survey(_plain(positions=positions, block_tracking="none"), tmp_path / "s.nc")
    back = read_survey(path)
    assert back.block_tracking == "none" and not back.tracked
    assert np.isnan(back.positions[1, 4:]).all() and np.isfinite(back.positions[1, :4]).all()
    assert validate_survey(path) == []


@pytest.mark.parametrize("value", ["None", "untracked", "", 0])
def test_another_block_tracking_is_a_breach_naming_file_attribute_and_rule(tmp_path, value):
    path = _with_attr(write_survey(_plain(), tmp_path / "s.nc"), "block_tracking", value)
    (violation,) = validate_survey(path)
    assert violation.file == str(path) and violation.variable == "block_tracking"
    assert "'tracked', 'none'" in violation.rule and repr(value) in violation.rule
    result = CliRunner().invoke(main, ["validate", str(path)])
    assert result.exit_code == 1
    assert f"INVALID {path}: block_tracking: " in result.output


def test_a_survey_refuses_an_unknown_tracking():
    with pytest.raises(ValueError, match="block_tracking"):
        _plain(block_tracking="sometimes")
