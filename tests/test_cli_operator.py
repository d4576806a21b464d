"""What monitoring tools and the person on call read (issue 13, items 5-7 and smaller ones).

Usage errors of ``status`` are UNKNOWN (3), a stale CRITICAL site stays
CRITICAL, JSON is strict and keeps its keys, performance data parses, errors
are one line, times end in ``Z``, and a site's settings can be seen.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner
from monitor_sites import site_survey

from gprwarn.cli import main
from gprwarn.core import WarningSettings
from gprwarn.site.ingest import ingest_file
from gprwarn.store import open_store
from gprwarn.survey import write_survey
from gprwarn.topology import EXTRA_NAMES, FEATURE_NAMES

CLOSING = (0.0, 0.0, 0.01, 0.02, 0.05, 0.1, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2)
#: One performance-data item as the plugin guidelines define it: a quoted label
#: without '=' (quotes doubled), a value of [-0-9.] or U, optional UOM, and
#: four thresholds of [-0-9.:~@] only (no exponent).
PERF_ITEM = re.compile(
    r"^'(?:[^'=|\n]|'')+'=(-?[0-9.]+(%|s|ms|us|B|KB|MB|TB|c)?|U)(;(~:)?-?[0-9.]*){0,4}$"
)


def _run(*args: str):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def _strict(text: str):
    """JSON as a strict reader takes it: NaN and Infinity are not JSON."""

    def refuse(name: str):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def _gappy_survey():
    """A quiet site whose last three epochs the coverage rule cannot judge.

    Epoch 3 keeps 3 of its 42 region blocks (no loop: a zero-length H1 bar, which
    reads as a 100 % drop), epoch 4 keeps 20, epoch 5 none (no feature at all).
    """
    survey = site_survey(site_id="gappy", convergence=[0.0] * 6)
    positions = survey.positions.copy()
    # the region: the 42 blocks nearest the opening on the reference
    near = np.argsort(np.linalg.norm(positions[0], axis=1))
    positions[3, near[3:]] = np.nan
    positions[4, near[20:]] = np.nan
    positions[5, near[:-2]] = np.nan
    return dataclasses.replace(survey, positions=positions)


@pytest.fixture(scope="module")
def store_path(tmp_path_factory):
    root = tmp_path_factory.mktemp("operator")
    db = root / "db.sqlite"
    fast = WarningSettings(noise_samples=24)
    surveys = [
        (site_survey(site_id="crit", convergence=CLOSING), fast),
        (site_survey(site_id="quiet", convergence=[0.0] * 4), fast),
        (_gappy_survey(), fast),
        (site_survey(site_id="tiny", convergence=[0.0] * 3, sigma=1e-7), fast),
    ]
    with open_store(db) as store:
        for survey, settings in surveys:
            path = write_survey(survey, root / f"{survey.site_id}.nc")
            assert ingest_file(store, path, settings=settings).status == "stored"
    return db


@pytest.fixture(scope="module")
def told_unknown(tmp_path_factory):
    """A store of one CRITICAL site created with the per-site setting stale_level=unknown."""
    root = tmp_path_factory.mktemp("told")
    settings = WarningSettings(noise_samples=24, stale_level="unknown")
    path = write_survey(site_survey(site_id="crit-u", convergence=CLOSING), root / "c.nc")
    with open_store(root / "db.sqlite") as store:
        assert ingest_file(store, path, settings=settings).status == "stored"
    return root / "db.sqlite"


# ---------------------------------------------------------------- item 5: exit codes


@pytest.mark.parametrize(
    "args",
    [["--bogus"], ["--max-age", "soon"], ["--stale-level", "sometimes"], ["--db"]],
)
def test_a_usage_error_of_status_is_unknown_in_one_line(store_path, args):
    result = _run("status", "--db", str(store_path), *args)
    assert result.exit_code == 3, result.output
    lines = result.output.splitlines()
    assert len(lines) == 1 and lines[0].startswith("UNKNOWN: gprwarn status: "), lines


def test_a_usage_error_of_status_exits_3_from_the_shell():
    done = subprocess.run(
        [sys.executable, "-m", "gprwarn", "status", "--max-age", "soon"],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 3
    assert done.stdout.startswith("UNKNOWN: gprwarn status: ") and "soon" in done.stdout


def test_other_commands_keep_usage_code_2(store_path):
    for args in (["history", "--bogus", "crit"], ["report", "crit"], ["site"]):
        assert CliRunner().invoke(main, args).exit_code == 2, args


# ---------------------------------------------------------------- item 6: stale


def test_a_stale_critical_site_stays_critical_and_says_stale(store_path):
    result = _run("status", "--db", str(store_path), "--max-age", "2d", "crit")
    assert result.exit_code == 2
    line = result.stdout.splitlines()[0]
    assert line.startswith("CRITICAL crit:") and "stale" in line
    assert "h1_drop" in line or "h1_trend" in line  # why it was CRITICAL is still said
    row = json.loads(_run("status", "--db", str(store_path), "--max-age", "2d", "--json").stdout)
    by_site = {r["site_id"]: r for r in row}
    assert by_site["crit"]["findings"][0]["rule"] == "stale"
    assert by_site["quiet"]["level"] == "UNKNOWN"  # an old OK is not an OK
    # asked for the old behaviour: UNKNOWN whatever the last level
    told = _run("status", "--db", str(store_path), "--max-age", "2d", "--stale-level", "unknown")
    assert told.exit_code == 3 and told.stdout.startswith("UNKNOWN")


def test_the_stale_level_is_a_per_site_setting_the_option_overrides(told_unknown):
    db = str(told_unknown)
    plain = _run("status", "--db", db, "--max-age", "2d", "crit-u")
    assert plain.exit_code == 3 and "stale" in plain.stdout
    kept = _run("status", "--db", db, "--max-age", "2d", "--stale-level", "keep")
    assert kept.exit_code == 2
    young = _run("status", "--db", db, "--max-age", "100000d", "crit-u")
    assert young.exit_code == 2 and "stale" not in young.stdout
    text = _run("site", "--db", db, "crit-u").stdout
    assert "reference epoch: 2026-01-01T00:00:00Z" in text and "stale_level: unknown" in text


# ---------------------------------------------------------------- item 7: output


def test_history_json_is_strict_and_keeps_every_key(store_path):
    keys, counts = None, []
    for site_id in ("crit", "gappy", "tiny"):
        text = _run("history", "--db", str(store_path), site_id, "--json").stdout
        rows = _strict(text)
        for row in rows:
            keys = keys or list(row)
            assert list(row) == keys, (site_id, set(row) ^ set(keys))
            counts += [row["h0_count"], row["h1_count"], row["n_missing"]]
    assert set(FEATURE_NAMES) | set(EXTRA_NAMES) <= set(keys)
    assert all(c is None or type(c) is int for c in counts) and any(c is None for c in counts)
    gappy = _strict(_run("history", "--db", str(store_path), "gappy", "--json").stdout)
    assert [r["relative_drop"] is None for r in gappy] == [False] * 3 + [True] * 3


def test_history_csv_has_the_same_columns_whatever_the_state(store_path):
    headers = []
    for site_id in ("crit", "gappy"):
        text = _run("history", "--db", str(store_path), site_id, "--csv").stdout
        reader = csv.DictReader(io.StringIO(text))
        rows = list(reader)
        headers.append(reader.fieldnames)
        assert all(None not in row and len(row) == len(reader.fieldnames) for row in rows)
        assert all(re.fullmatch(r"\d*", row["h1_count"]) for row in rows)  # integers
        assert "nan" not in text.lower()
    assert headers[0] == headers[1]


def test_the_feature_keys_are_the_topology_features():
    from gprwarn.site.status import FEATURE_KEYS

    assert FEATURE_KEYS[: len(FEATURE_NAMES) + len(EXTRA_NAMES)] == FEATURE_NAMES + EXTRA_NAMES


def test_status_json_objects_have_every_key_whatever_the_state(store_path, tmp_path):
    from gprwarn.site.status import STATUS_KEYS

    rows = _strict(_run("status", "--db", str(store_path), "--json", "crit", "gappy", "x").stdout)
    assert [list(r) for r in rows] == [list(STATUS_KEYS)] * 3
    by_site = {r["site_id"]: r for r in rows}
    assert type(by_site["crit"]["h1_count"]) is int and type(by_site["crit"]["n_missing"]) is int
    assert by_site["gappy"]["relative_drop"] is None and by_site["gappy"]["usable"] is False
    assert by_site["x"]["latest_epoch"] is None
    empty = _strict(_run("status", "--db", str(tmp_path / "none.sqlite"), "--json").stdout)
    assert [list(r) for r in empty] == [list(STATUS_KEYS)]


def _perf_items(line: str) -> list[str]:
    perf = line.split(" | ", 1)[1]
    items = re.findall(r"'(?:[^']|'')+'=\S*", perf)
    assert " ".join(items) == perf
    return items


def test_perfdata_is_fixed_notation_and_unknown_is_U(store_path):
    out = _run("status", "--db", str(store_path), "--perfdata", "crit", "gappy", "tiny").stdout
    items = _perf_items(out.splitlines()[0])
    assert len(items) == 15 and all(PERF_ITEM.match(item) for item in items), items
    assert not [item for item in items if "e-" in item.split("=", 1)[1]]
    by_label = {item.split("=")[0]: item.split("=", 1)[1] for item in items}
    # the unusable latest epoch of 'gappy' (no block detected) is unknown, not a 100 % drop
    assert by_label["'gappy h1_drop'"].startswith("U;")
    assert by_label["'gappy h1_longest'"].startswith("U;")
    tiny_warn = by_label["'tiny h1_drop'"].split(";")[1]
    assert tiny_warn.startswith("~:0.0000") and float(tiny_warn[2:]) > 0


def test_perfdata_of_an_unknown_site_has_no_separator(store_path):
    out = _run("status", "--db", str(store_path), "--perfdata", "nowhere").stdout
    assert "|" not in out and out.startswith("UNKNOWN nowhere:")


def test_perfdata_labels_are_safe_for_any_site_id():
    from gprwarn.cli.status import _perfdata
    from gprwarn.site.status import blank_status

    row = blank_status("a='b'|c\nd=e", "OK", "fine")
    row.update(
        latest_epoch="2026-01-01T00:00:00Z",
        usable=True,
        relative_drop=0.001,
        noise_band_high=0.01,
        critical_drop=0.03,
        h1_longest_length=16.0,
        h1_count=15,
        n_missing=0,
        n_region=42,
    )
    perf = _perfdata(row)
    assert "\n" not in perf and "|" not in perf
    items = re.findall(r"'(?:[^']|'')+'=\S*", perf)
    assert len(items) == 5 and all(PERF_ITEM.match(item) for item in items), items


def test_the_report_chart_leaves_a_gap_for_an_unusable_epoch(store_path, tmp_path, monkeypatch):
    import gprwarn.report as report

    figures = []

    def keep(fig, path):
        figures.append((path.name, fig))
        return path

    monkeypatch.setattr(report, "_save", keep)
    with open_store(store_path) as store:
        report.make_report(store, "gappy", tmp_path / "r")
        n = len(store.epochs("gappy"))
    fig = dict(figures)["longest_h1.png"]
    ax = fig.axes[0]
    measured = [line for line in ax.get_lines() if line.get_color() == "black"]
    assert len(measured) == 1
    values = np.asarray(measured[0].get_ydata(), dtype=float)
    assert len(values) == n
    assert np.isfinite(values[:3]).all() and np.isnan(values[3:]).all()  # a gap, not a 0 m bar
    # the reference, the band and the CRITICAL line leave the same gap (steps: 2 points an epoch)
    for label in ("reference", "CRITICAL drop"):
        (line,) = [x for x in ax.get_lines() if x.get_label() == label]
        steps = np.asarray(line.get_ydata(), dtype=float)
        assert np.isfinite(steps[:6]).all() and np.isnan(steps[6:]).all(), label
    grey = [p for p in ax.patches if p.get_label().startswith("not judged")]
    assert len(grey) == 1 and len(ax.patches) == 3  # a shade per unjudged epoch, one labelled
    page = (tmp_path / "r" / "index.html").read_text()
    assert "drop <b>unknown</b>: the latest epoch cannot be judged" in page


# ---------------------------------------------------------------- smaller items


def test_the_report_shows_times_with_z(store_path, tmp_path):
    result = _run("report", "--db", str(store_path), "crit", "-o", str(tmp_path / "r"))
    assert result.exit_code == 0
    page = (tmp_path / "r" / "index.html").read_text()
    assert "latest epoch <b>2026-01-12T00:00:00Z</b>" in page
    assert "reference epoch 2026-01-01T00:00:00Z</footer>" in page


def test_an_ingest_conflict_names_the_epoch_to_the_nanosecond(tmp_path):
    survey = site_survey(site_id="ns", convergence=[0.0, 0.0])
    survey = dataclasses.replace(survey, times=survey.times + np.timedelta64(500, "ms"))
    other = dataclasses.replace(survey, positions=survey.positions + 0.01)
    with open_store(tmp_path / "db.sqlite") as store:
        first = write_survey(survey, tmp_path / "a.nc")
        second = write_survey(other, tmp_path / "b.nc")
        assert ingest_file(store, first, settings=WarningSettings(noise_samples=8)).status == (
            "stored"
        )
        refused = ingest_file(store, second)
    assert refused.status == "rejected"
    assert "epoch 2026-01-01T00:00:00.5Z of site 'ns'" in refused.message


def _corrupt(tmp_path):
    db = tmp_path / "junk.sqlite"
    db.write_bytes(b"not a database at all" * 200)
    return db


@pytest.mark.parametrize(
    "args",
    [
        ["history", "s"],
        ["report", "s", "-o", "OUT"],
        ["forget", "--yes", "s"],
        ["site", "s"],
    ],
)
def test_errors_are_one_line_named_by_the_command(tmp_path, args):
    db = _corrupt(tmp_path)
    args = [a.replace("OUT", str(tmp_path / "out")) for a in args]
    result = CliRunner().invoke(main, [args[0], "--db", str(db), *args[1:]])
    assert result.exit_code == 1, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"gprwarn {args[0]}: "), lines
    assert str(db) in lines[0]


def test_status_on_a_broken_store_is_one_unknown_line(tmp_path):
    db = _corrupt(tmp_path)
    result = CliRunner().invoke(main, ["status", "--db", str(db)])
    assert result.exit_code == 3
    assert result.stdout.startswith("UNKNOWN: gprwarn status: ") and str(db) in result.stdout
    assert len(result.stdout.splitlines()) == 1


def test_a_report_that_cannot_be_written_is_one_line(store_path, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("in the way")
    result = CliRunner().invoke(
        main, ["report", "--db", str(store_path), "crit", "-o", str(blocker / "r")]
    )
    assert result.exit_code == 1 and not isinstance(result.exception, OSError | KeyError)
    assert result.stderr.startswith("gprwarn report: ") and len(result.stderr.splitlines()) == 1


def test_site_shows_its_settings(store_path):
    info = _strict(_run("site", "--db", str(store_path), "crit", "--json").stdout)
    assert info["site_id"] == "crit" and info["reference_epoch"] == "2026-01-01T00:00:00Z"
    assert info["region_blocks"] == 42 and info["region_size"] == 42
    band = info["noise_band"]
    assert band["samples"] == 24 and band["drop_high"] > 0 > band["drop_low"]
    assert info["warning"]["model"] == "none" and info["warning"]["stale_level"] == "keep"
    assert set(WarningSettings().to_dict()) - {"extra", "region_size"} <= set(info["warning"])
    text = _run("site", "--db", str(store_path), "quiet").stdout
    assert "reference epoch: 2026-01-01T00:00:00Z" in text and "model: none" in text
    missing = CliRunner().invoke(main, ["site", "--db", str(store_path), "nowhere"])
    assert missing.exit_code == 1
    assert missing.stderr.strip() == "gprwarn site: site 'nowhere' is not in the store"


def test_ingest_says_which_given_options_an_existing_site_did_not_take(tmp_path):
    db = tmp_path / "db.sqlite"
    first = write_survey(site_survey(site_id="s", convergence=[0.0] * 3), tmp_path / "a.nc")
    later = site_survey(site_id="s", convergence=[0.0] * 2, first_epoch=3, seed=2)
    later_path = write_survey(later, tmp_path / "b.nc")
    again = site_survey(site_id="s", convergence=[0.0] * 2, first_epoch=5, seed=3)
    again_path = write_survey(again, tmp_path / "c.nc")
    new = write_survey(site_survey(site_id="n", convergence=[0.0] * 3), tmp_path / "n.nc")
    assert _run("ingest", "--db", str(db), "--model", "none", str(first)).exit_code == 0

    told = _run(
        "ingest", "--db", str(db), "--model", "none", "--region-size", "30", "--band-z", "3",
        str(later_path), str(new),
    )  # fmt: skip
    assert told.exit_code == 0
    notes = [line for line in told.stderr.splitlines() if line.startswith("gprwarn ingest:")]
    assert len(notes) == 1 and "'s'" in notes[0]  # the new site 'n' took them
    assert "--region-size 30 (the site's: 42)" in notes[0]
    assert "--band-z 3.0 (the site's: 4.0)" in notes[0] and "--model" not in notes[0]
    with open_store(db) as store:
        assert store.get_site("n").settings["region_size"] == 30
    same = _run("ingest", "--db", str(db), "--model", "none", str(again_path))
    assert same.exit_code == 0 and "gprwarn ingest:" not in same.stderr


def test_synth_has_the_gprwarn_version():
    from gprwarn import __version__
    from synth.cli import main as synth

    result = CliRunner().invoke(synth, ["--version"])
    assert result.exit_code == 0 and __version__ in result.output and "synth" in result.output


def test_no_nan_reaches_status_json(store_path):
    rows = _strict(_run("status", "--db", str(store_path), "--json").stdout)
    numbers = [v for r in rows for v in r.values() if isinstance(v, float)]
    assert numbers and all(math.isfinite(v) for v in numbers)
