"""A site is founded on its event 0, whichever process gets there first.

Two cron jobs ingesting one new site's files used to race: the one with the
later files could found the site on event 3, and the natural state was then
refused. Now only a file with an event-0 epoch founds a site (unless asked
otherwise), and ``status`` flags a site whose reference is not event 0.
"""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from monitor_sites import one_epoch, site_survey

from gprwarn.cli import main
from gprwarn.core import Level, WarningSettings, worst
from gprwarn.site.ingest import REJECTED, STORED, ingest_file, ingest_paths
from gprwarn.site.status import site_status
from gprwarn.store import open_store
from gprwarn.survey import Survey, write_survey

FAST = WarningSettings(noise_samples=24)
CONVERGENCE = (0.0, 0.0, 0.01, 0.02, 0.05, 0.1)


def _one_epoch_files(folder: Path) -> tuple[Survey, list[Path]]:
    """The site's survey and one file per epoch (events 0..5), as a radar crew drops them."""
    survey = site_survey(convergence=CONVERGENCE)
    files = []
    for i in range(survey.n_epochs):
        files.append(write_survey(one_epoch(survey, i), folder / f"e{i}.nc"))
    return survey, files


def _ns(survey: Survey, index: int) -> int:
    return int(survey.times[index].astype("datetime64[ns]").astype(np.int64))


def test_a_file_without_event_0_does_not_found_a_site(tmp_path):
    survey, files = _one_epoch_files(tmp_path)
    db = tmp_path / "db.sqlite"
    with open_store(db) as store:
        result = ingest_file(store, files[3], settings=FAST)
        assert result.status == REJECTED
        assert result.message == (
            f"{files[3]}: event: site 'site-a' has no reference yet and this file has no "
            "event-0 epoch to found it on: ingest its event-0 file first (nothing stored; a "
            "later run takes this file), or pass --found-without-event-0 if the survey has "
            "no event 0"
        )
        assert store.site_ids() == []
        # The event-0 file founds it; the refused file is then taken as any other.
        assert ingest_file(store, files[0], settings=FAST).status == STORED
        assert ingest_file(store, files[3], settings=FAST).status == STORED
        assert store.get_site("site-a").reference_ns == _ns(survey, 0)


def test_a_batch_of_later_files_alone_founds_nothing(tmp_path):
    _, files = _one_epoch_files(tmp_path)
    results = ingest_paths(tmp_path / "db.sqlite", files[3:], settings=FAST, jobs=1)
    assert [r.status for r in results] == [REJECTED] * 3
    assert all("has no reference yet" in r.message for r in results)
    with open_store(tmp_path / "db.sqlite") as store:
        assert store.site_ids() == []


def test_found_without_event_0_when_asked_and_status_says_so(tmp_path):
    survey, files = _one_epoch_files(tmp_path)
    db = tmp_path / "db.sqlite"
    results = ingest_paths(db, files[3:], settings=FAST, found_without_event_0=True)
    assert {r.status for r in results} == {STORED}
    with open_store(db) as store:
        assert store.get_site("site-a").reference_ns == _ns(survey, 3)
        status = site_status(store, "site-a")
    # Asked for: a note, not a level. The level is what the channels say of the
    # epochs since event 3 (the ring kept converging: the movement key's WARNING).
    note = status["findings"][-1]
    others = [Level[f["level"]] for f in status["findings"][:-1]]
    assert status["reference_event"] == 3 and status["level"] == worst(others).name
    assert [f["rule"] for f in status["findings"][:-1]] == ["movement"]
    assert (note["rule"], note["level"], note["value"]) == ("reference", "OK", 3.0)
    assert "event 3" in note["reason"] and "as asked" in note["reason"]


def test_status_flags_a_site_founded_on_a_later_event_by_accident(tmp_path):
    """A store written before ingest refused such founding: its site is flagged UNKNOWN."""
    _, files = _one_epoch_files(tmp_path)
    db = tmp_path / "db.sqlite"
    ingest_paths(db, files[3:], settings=FAST, found_without_event_0=True)
    with sqlite3.connect(db) as conn:  # as the old code stored it: no record of a choice
        conn.execute("UPDATE sites SET settings = ?", (json.dumps(FAST.to_dict()),))
    result = CliRunner().invoke(main, ["status", "--db", str(db), "--json"])
    (row,) = json.loads(result.stdout)
    # UNKNOWN from the wrong reference, unless a channel raises more: here the ring
    # kept converging after event 3, and the movement key says WARNING.
    others = [Level[f["level"]] for f in row["findings"][:-1]]
    expected = worst([Level.UNKNOWN, *others])
    assert result.exit_code == int(expected), result.output
    assert row["level"] == expected.name and row["reference_event"] == 3
    assert row["reference_epoch"] == "2026-01-04T00:00:00Z"
    finding = row["findings"][-1]
    assert (finding["rule"], finding["level"]) == ("reference", "UNKNOWN")
    assert "not on event 0" in finding["reason"] and "gprwarn forget site-a" in finding["reason"]
    line = CliRunner().invoke(main, ["status", "--db", str(db)]).stdout
    assert line.startswith(f"{expected.name} site-a:") and "reference: founded on epoch" in line


def test_status_of_a_site_founded_on_event_0_has_no_reference_finding(tmp_path):
    _, files = _one_epoch_files(tmp_path)
    db = tmp_path / "db.sqlite"
    ingest_paths(db, files, settings=FAST)
    with open_store(db) as store:
        status = site_status(store, "site-a")
    assert status["reference_event"] == 0
    assert all(f["rule"] != "reference" for f in status["findings"])


def _cli(db: Path, files: list[Path]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "gprwarn", "ingest", "--db", str(db), "--model", "none"]
        + [str(f) for f in files],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.fixture(scope="module")
def one_batch(tmp_path_factory) -> tuple[Survey, list[Path], Path]:
    """The site's files, and the store one batch of all of them makes (no race)."""
    folder = tmp_path_factory.mktemp("race")
    survey, files = _one_epoch_files(folder)
    db = folder / "one.sqlite"
    result = CliRunner().invoke(
        main, ["ingest", "--db", str(db), "--model", "none", *map(str, files)]
    )
    assert result.exit_code == 0, result.output
    return survey, files, db


@pytest.mark.parametrize("head_start", [0.0, 0.5, 1.5])
def test_two_processes_founding_one_site_found_it_on_event_0(tmp_path, one_batch, head_start):
    """Two real ingest processes, one with the site's first files, one with its later
    ones, the later one started ``head_start`` s earlier (it used to win from 0.4 s
    on). After the next run of both, the store is what one batch of all files makes."""
    survey, files, serial_db = one_batch
    db = tmp_path / "race.sqlite"
    later = _cli(db, files[3:])
    time.sleep(head_start)  # not a timing assertion: it only shapes the race
    first = _cli(db, files[:3])
    outcomes = [p.communicate(timeout=300) for p in (later, first)]
    for process, (_, err) in zip((later, first), outcomes, strict=True):
        assert "Traceback" not in err
        assert process.returncode in (0, 1), err
        for line in err.splitlines():
            if line.startswith("REJECTED"):
                # Only the later files may be turned away, and only for want of a reference.
                assert "has no reference yet" in line and "e0.nc" not in line, line
    with open_store(db) as store:
        assert store.get_site("site-a").reference_ns == _ns(survey, 0)
    # The next cron run takes whatever was turned away.
    again = _cli(db, files[3:])
    _, err = again.communicate(timeout=300)
    assert again.returncode == 0, err
    with open_store(db) as raced, open_store(serial_db) as serial:
        assert raced.get_site("site-a").reference == serial.get_site("site-a").reference
        assert [(s.time_ns, s.level) for s in raced.summaries("site-a")] == [
            (s.time_ns, s.level) for s in serial.summaries("site-a")
        ]


def test_the_cli_option_founds_without_event_0_in_parallel_too(tmp_path):
    survey, files = _one_epoch_files(tmp_path)
    for jobs, name in (("1", "serial"), ("2", "parallel")):
        db = tmp_path / f"{name}.sqlite"
        args = ["ingest", "--db", str(db), "--model", "none", "--jobs", jobs]
        refused = CliRunner().invoke(main, [*args, *map(str, files[3:])])
        assert refused.exit_code == 1 and refused.stderr.count("has no reference yet") == 3
        asked = CliRunner().invoke(main, [*args, "--found-without-event-0", *map(str, files[3:])])
        assert asked.exit_code == 0, asked.output
        with open_store(db) as store:
            assert store.get_site("site-a").reference_ns == _ns(survey, 3)


def test_deferred_files_found_their_site_on_the_first_listed_one_first():
    """In parallel, the deferred files come back in completion order; the site's first
    listed file must go out alone before its others, which would race to found it."""
    from gprwarn.site.ingest import DEFERRED, FileResult, _founders_first

    files = ["a/e3.nc", "a/e4.nc", "a/e5.nc", "b/x1.nc", "b/x2.nc"]
    back = [
        FileResult(path, DEFERRED, site_id=path[0])
        for path in ("a/e5.nc", "b/x2.nc", "a/e3.nc", "b/x1.nc", "a/e4.nc")
    ]
    assert _founders_first(back, files) == [
        ["a/e3.nc", "b/x1.nc"],
        ["a/e4.nc", "a/e5.nc", "b/x2.nc"],
    ]
    assert _founders_first([], files) == [[], []]
