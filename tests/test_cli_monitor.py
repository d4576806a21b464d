"""The ingest/status/history/report commands: exit codes, output formats, concurrency, SIGKILL."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner
from monitor_sites import one_epoch, site_survey

from gprwarn.cli import main
from gprwarn.store import open_store
from gprwarn.survey import read_survey, validate_survey, write_survey
from gprwarn.topology import FEATURE_NAMES

DATA = Path(__file__).parent / "data"
CLOSING = (0.0, 0.0, 0.01, 0.02, 0.05, 0.1, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2)
PERF_ITEM = re.compile(
    r"^'(?:[^']|'')+'=(-?[0-9.e+-]+(%|s|ms|us|B|KB|MB|TB|c)?|U)(;(~:)?-?[0-9.e+-]*){0,4}$"
)


def _run(*args: str, env: dict | None = None):
    return CliRunner().invoke(main, list(args), env=env, catch_exceptions=False)


@pytest.fixture(scope="module")
def sites(tmp_path_factory):
    """Three sites: quiet (OK), one step of closing (WARNING), closing on (CRITICAL).

    Ingested with the rules alone (``--model none``), so each site's level is the
    rules' by construction and these tests are about the commands; the shipped
    model, on by default, calls the one 0.3 m step collapse imminent (its labels:
    0.5 % of the opening's height in one epoch), see ``test_ingest_uses_*``.
    """
    root = tmp_path_factory.mktemp("sites")
    files = {
        "quiet": write_survey(site_survey(site_id="quiet", convergence=[0.0] * 6), root / "q.nc"),
        "warn": write_survey(site_survey(site_id="warn", convergence=(0, 0, 0.3)), root / "w.nc"),
        "crit": write_survey(site_survey(site_id="crit", convergence=CLOSING), root / "c.nc"),
    }
    db = root / "db.sqlite"
    result = _run("ingest", "--db", str(db), "--model", "none", str(root))
    assert result.exit_code == 0, result.output
    return db, files


def test_ingest_lines_and_summary(tmp_path, sites):
    _, files = sites
    db = tmp_path / "db.sqlite"
    result = _run("ingest", "--db", str(db), str(files["quiet"]))
    assert result.exit_code == 0
    assert result.stdout.splitlines()[0].startswith(f"stored {files['quiet']}: site quiet: 6")
    again = _run("ingest", "--db", str(db), str(files["quiet"]))
    assert again.exit_code == 0 and again.stdout.startswith("unchanged")
    assert "1 file: 0 stored (0 new epochs), 1 unchanged, 0 rejected" in again.stdout


def test_ingest_with_a_broken_file_exits_1_and_stores_the_rest(tmp_path, sites):
    _, files = sites
    db = tmp_path / "db.sqlite"
    broken = DATA / "broken" / "duplicate_block_id.nc"
    result = _run("ingest", "--db", str(db), str(broken), str(files["quiet"]))
    assert result.exit_code == 1
    rejected = [line for line in result.stderr.splitlines() if line.startswith("REJECTED")]
    expected = "; ".join(str(v) for v in validate_survey(broken))
    assert rejected == [f"REJECTED {expected}"]
    assert str(broken) in expected and "block_id" in expected
    with open_store(db) as store:
        assert store.site_ids() == ["quiet"]


def test_status_exit_codes_are_the_worst_shown(sites):
    db, _ = sites
    for args, code in [
        (["quiet"], 0),
        (["warn"], 1),
        (["crit"], 2),
        ([], 2),
        (["quiet", "warn"], 1),
        (["nowhere"], 3),
        (["quiet", "nowhere"], 3),
        (["warn", "nowhere"], 1),
    ]:
        result = _run("status", "--db", str(db), *args)
        assert result.exit_code == code, (args, result.output)
    lines = _run("status", "--db", str(db)).stdout.splitlines()
    assert [line.split()[:2] for line in lines] == [
        ["CRITICAL", "crit:"],
        ["WARNING", "warn:"],
        ["OK", "quiet:"],
    ]
    assert "h1_drop" in lines[0] and "noise band" in lines[1]
    unknown = _run("status", "--db", str(db), "nowhere").stdout
    assert unknown.strip() == "UNKNOWN nowhere: site 'nowhere' is not in the store"


def test_status_json(sites):
    db, _ = sites
    rows = json.loads(_run("status", "--db", str(db), "--json").stdout)
    by_site = {r["site_id"]: r for r in rows}
    assert {k: r["level"] for k, r in by_site.items()} == {
        "crit": "CRITICAL",
        "quiet": "OK",
        "warn": "WARNING",
    }
    crit = by_site["crit"]
    ref, now = crit["reference_h1_longest_length"], crit["h1_longest_length"]
    assert crit["relative_drop"] == pytest.approx((ref - now) / ref)
    assert crit["relative_drop"] > crit["critical_drop"] > crit["noise_band_high"] > 0
    assert crit["latest_epoch"] == "2026-01-12T00:00:00Z" and crit["event"] == 11
    assert crit["findings"][0]["rule"] in ("h1_drop", "h1_trend")


def test_status_perfdata_follows_the_plugin_format(sites):
    db, _ = sites
    out = _run("status", "--db", str(db), "--perfdata").stdout.splitlines()
    text, perf = out[0].split(" | ")
    assert text.startswith("CRITICAL crit:") and all("|" not in line for line in out[1:])
    items = re.findall(r"'(?:[^']|'')+'=\S*", perf)
    assert " ".join(items) == perf and len(items) == 3 * 5
    assert all(PERF_ITEM.match(item) for item in items), items
    drop = next(item for item in items if item.startswith("'crit h1_drop'="))
    value, warn, crit = re.match(
        r"^'crit h1_drop'=([0-9.]+)%;~:([0-9.]+);~:([0-9.]+);;$", drop
    ).groups()
    assert float(value) > float(crit) > float(warn) > 0  # CRITICAL site: beyond both


def test_status_of_an_empty_store_and_a_stale_site(tmp_path, sites):
    empty = _run("status", "--db", str(tmp_path / "empty.sqlite"))
    assert empty.exit_code == 3 and empty.stdout.startswith("UNKNOWN:")
    # A missing store is "no such store" now, not an empty one (issue 13, item 9).
    assert "no such store" in empty.stdout and not (tmp_path / "empty.sqlite").exists()
    db, _ = sites
    stale = _run("status", "--db", str(db), "--max-age", "2d", "quiet")
    assert stale.exit_code == 3
    assert "stale: latest survey is" in stale.stdout and "older than 2 d" in stale.stdout
    young = _run("status", "--db", str(db), "--max-age", "100000d", "quiet")
    assert young.exit_code == 0
    bad = _run("status", "--db", str(db), "--max-age", "soon")
    assert bad.exit_code == 3  # issue 13: a usage error of status is UNKNOWN, not CRITICAL


def test_history_csv_and_json(sites):
    db, _ = sites
    result = _run("history", "--db", str(db), "crit", "--csv")
    rows = list(csv.DictReader(io.StringIO(result.stdout)))
    assert len(rows) == len(CLOSING)
    assert set(FEATURE_NAMES) <= set(rows[0])
    with open_store(db) as store:
        levels = [s.level for s in store.summaries("crit")]
    names = ["OK", "WARNING", "CRITICAL", "UNKNOWN"]
    assert [r["level"] for r in rows] == [names[x] for x in levels]
    as_json = json.loads(_run("history", "--db", str(db), "crit", "--json").stdout)
    assert [r["time"] for r in as_json] == [r["time"] for r in rows]
    table = _run("history", "--db", str(db), "crit").stdout.splitlines()
    assert len(table) == len(CLOSING) + 1
    assert _run("history", "--db", str(db), "nowhere").exit_code == 1


def test_report_command(tmp_path, sites):
    db, _ = sites
    result = _run("report", "--db", str(db), "crit", "-o", str(tmp_path / "r"))
    assert result.exit_code == 0 and (tmp_path / "r" / "index.html").exists()
    assert _run("report", "--db", str(db), "nowhere", "-o", str(tmp_path / "x")).exit_code == 1


def test_default_store_location(tmp_path, sites):
    _, files = sites
    env = {"XDG_DATA_HOME": str(tmp_path / "xdg"), "GPRWARN_DB": None}
    assert _run("ingest", str(files["quiet"]), env=env).exit_code == 0
    assert (tmp_path / "xdg" / "gprwarn" / "gprwarn.sqlite").exists()
    assert _run("status", env=env).exit_code == 0
    env = {"GPRWARN_DB": str(tmp_path / "env.sqlite")}
    assert _run("ingest", str(files["quiet"]), env=env).exit_code == 0
    assert (tmp_path / "env.sqlite").exists()


def _gprwarn(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "gprwarn", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


def test_status_imports_no_heavy_library(sites):
    db, _ = sites
    out = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "gprwarn", "status", "--db", str(db)],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 2
    imported = {line.split("|")[-1].strip().split(".")[0] for line in out.stderr.splitlines()}
    assert "gprwarn" in imported
    heavy = {"numpy", "scipy", "ripser", "xarray", "matplotlib", "netCDF4", "sklearn"}
    assert imported.isdisjoint(heavy), imported & heavy


def test_four_processes_at_once_store_every_epoch_once(tmp_path):
    own = []
    for i in range(4):
        survey = site_survey(site_id=f"p{i}", convergence=CLOSING[:5], seed=i)
        own.append(write_survey(survey, tmp_path / f"own{i}.nc"))
    shared = write_survey(site_survey(site_id="shared", convergence=CLOSING), tmp_path / "s.nc")
    copies = [shutil.copy(shared, tmp_path / f"copy{i}.nc") for i in range(4)]
    db = tmp_path / "db.sqlite"
    procs = [
        _gprwarn("ingest", "--db", str(db), str(copies[i]), str(own[i]), str(shared))
        for i in range(4)
    ]
    outs = [p.communicate(timeout=120) for p in procs]
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err
        assert "locked" not in err
    with sqlite3.connect(db) as conn:
        rows = conn.execute("SELECT site_id, time_ns FROM epochs").fetchall()
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    expected = {(f"p{i}", t) for i in range(4) for t in range(5)} | {
        ("shared", t) for t in range(len(CLOSING))
    }
    assert len(rows) == len(set(rows)) == len(expected)
    with open_store(db) as store:
        assert sorted(store.site_ids()) == ["p0", "p1", "p2", "p3", "shared"]
        assert all(len(r.region_positions) == 42 for r in store.epochs("shared"))


def test_sigkill_mid_batch_leaves_a_sound_store_and_a_rerun_completes(tmp_path):
    batch = tmp_path / "batch"
    survey = site_survey(site_id="k", convergence=[0.0] * 3 + [0.05 * i for i in range(57)])
    for i in range(survey.n_epochs):
        write_survey(one_epoch(survey, i), batch / f"e{i:03d}.nc")
    db = tmp_path / "db.sqlite"
    proc = _gprwarn("ingest", "--db", str(db), str(batch))
    deadline = time.monotonic() + 60
    stored = 0
    while time.monotonic() < deadline and stored < 5:
        time.sleep(0.01)
        if db.exists():
            try:
                with sqlite3.connect(db, timeout=5) as conn:
                    stored = conn.execute("SELECT count(*) FROM epochs").fetchone()[0]
            except sqlite3.OperationalError:
                pass
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    with sqlite3.connect(db) as conn:
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        partial = conn.execute("SELECT count(*) FROM epochs").fetchone()[0]
    assert 5 <= partial < survey.n_epochs
    rerun = _gprwarn("ingest", "--db", str(db), str(batch))
    _, err = rerun.communicate(timeout=120)
    assert rerun.returncode == 0, err
    clean = tmp_path / "clean.sqlite"
    assert _run("ingest", "--db", str(clean), str(batch)).exit_code == 0
    with open_store(db) as a, open_store(clean) as b:
        got = [(s.time_ns, s.level, s.features) for s in a.summaries("k")]
        want = [(s.time_ns, s.level, s.features) for s in b.summaries("k")]
    assert got == want and len(got) == survey.n_epochs


def test_a_corrupt_store_is_a_clear_error(tmp_path, sites):
    _, files = sites
    db = tmp_path / "junk.sqlite"
    db.write_bytes(b"not a database at all" * 200)
    status = _run("status", "--db", str(db))
    assert status.exit_code == 3 and str(db) in status.stdout
    ingest = _run("ingest", "--db", str(db), str(files["quiet"]))
    assert ingest.exit_code == 3 and str(db) in ingest.stderr


def test_ingest_model_option(tmp_path):
    """--model: a bad file is refused before any file is read; 'default' joins the rules."""
    survey = site_survey(site_id="m", convergence=[0.0, 0.0, 0.0, 1.5], seed=4)
    path = write_survey(survey, tmp_path / "m.nc")
    db = tmp_path / "db.sqlite"
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "something else"}')
    for model in (str(tmp_path / "absent.json"), str(bad)):
        result = CliRunner().invoke(main, ["ingest", "--db", str(db), "--model", model, str(path)])
        assert result.exit_code == 2
        assert "--model" in result.output and Path(model).name in result.output
        assert not db.exists()  # nothing stored, not even an empty store
    result = CliRunner().invoke(main, ["ingest", "--db", str(db), "--model", "default", str(path)])
    assert result.exit_code == 0, result.output
    with open_store(db) as store:
        assert store.get_site("m").settings["extra"] == {"model": "default"}
        rules = {f["rule"] for s in store.summaries("m") for f in s.findings}
    assert "model" in rules  # the collapsed last epoch: the model has its say


def test_ingest_uses_the_shipped_model_unless_told_none(tmp_path):
    """The shipped model is on by default; --model none leaves a new site to the rules alone."""
    db = tmp_path / "db.sqlite"
    on = write_survey(site_survey(site_id="on", convergence=[0.0, 0.0, 1.5]), tmp_path / "on.nc")
    assert CliRunner().invoke(main, ["ingest", "--db", str(db), str(on)]).exit_code == 0
    off = write_survey(
        site_survey(site_id="off", convergence=[0.0, 0.0, 1.5]), tmp_path / "off.nc"
    )
    result = CliRunner().invoke(main, ["ingest", "--db", str(db), "--model", "none", str(off)])
    assert result.exit_code == 0, result.output
    with open_store(db) as store:
        assert store.get_site("on").settings["extra"] == {"model": "default"}
        assert store.get_site("off").settings["extra"] == {"model": "none"}
        rules_on = {f["rule"] for s in store.summaries("on") for f in s.findings}
        rules_off = {f["rule"] for s in store.summaries("off") for f in s.findings}
    assert "model" in rules_on  # the collapsed last epoch: the model has its say
    assert rules_off and "model" not in rules_off


def test_quiet_site_without_uncertainty_is_unknown_not_an_alarm(tmp_path):
    """No position_sigma, no noise band: the rules say UNKNOWN and the shipped model,
    on by default, stays silent (it once called every such quiet epoch collapse
    imminent, its inputs falling back to floors without a band)."""
    quiet = read_survey(Path(__file__).parent.parent / "samples" / "quiet20.nc")
    path = write_survey(
        dataclasses.replace(quiet, site_id="nosigma", position_sigma=None, sigma=None),
        tmp_path / "nosigma.nc",
    )
    db = tmp_path / "s.sqlite"
    assert _run("ingest", "--db", str(db), str(path)).exit_code == 0
    history = json.loads(_run("history", "--db", str(db), "nosigma", "--json").stdout)
    assert len(history) == 20
    assert {epoch["level"] for epoch in history} == {"UNKNOWN"}
    assert all("model" not in epoch["reason"] for epoch in history)
    assert _run("status", "--db", str(db)).exit_code == 3


def test_a_sites_missing_model_rejects_its_files_and_stores_nothing(tmp_path):
    """A site created with --model FILE whose file is gone: one clear line, exit 1,
    nothing of that file stored, and the other sites' files in the batch still go in."""
    model = tmp_path / "model.json"
    shutil.copy(Path(__file__).parent.parent / "gprwarn" / "data" / "default_model.json", model)
    first = write_survey(site_survey(site_id="m", convergence=[0.0] * 3), tmp_path / "first.nc")
    later = site_survey(site_id="m", convergence=[0.0] * 3, first_epoch=3, seed=1)
    later_path = write_survey(later, tmp_path / "later.nc")
    other = write_survey(site_survey(site_id="other", convergence=[0.0] * 3), tmp_path / "o.nc")
    db = tmp_path / "s.sqlite"
    assert _run("ingest", "--db", str(db), "--model", str(model), str(first)).exit_code == 0
    before = json.loads(_run("history", "--db", str(db), "m", "--json").stdout)
    model.unlink()

    result = _run("ingest", "--db", str(db), str(later_path), str(other))
    assert result.exit_code == 1
    rejected = [line for line in result.stderr.splitlines() if line.startswith("REJECTED")]
    assert len(rejected) == 1
    assert str(later_path) in rejected[0] and str(model) in rejected[0]
    assert "(file): cannot be read" in rejected[0] and "nothing stored" in rejected[0]
    assert json.loads(_run("history", "--db", str(db), "m", "--json").stdout) == before
    assert len(json.loads(_run("history", "--db", str(db), "other", "--json").stdout)) == 3
    with sqlite3.connect(db) as con:
        assert con.execute("PRAGMA integrity_check").fetchone() == ("ok",)


def test_forget_removes_named_sites_in_one_transaction_or_none(tmp_path):
    db = tmp_path / "s.sqlite"
    for site_id in ("a", "b"):
        survey = site_survey(site_id=site_id, convergence=[0.0] * 3)
        path = write_survey(survey, tmp_path / site_id)
        assert _run("ingest", "--db", str(db), "--model", "none", str(path)).exit_code == 0

    unknown = _run("forget", "--db", str(db), "--yes", "a", "nowhere")
    assert unknown.exit_code == 1 and "no site 'nowhere'; nothing removed" in unknown.stderr
    declined = CliRunner().invoke(main, ["forget", "--db", str(db), "a"], input="n\n")
    assert declined.exit_code == 1
    with open_store(db) as store:
        assert store.site_ids() == ["a", "b"]

    done = _run("forget", "--db", str(db), "--yes", "a")
    assert done.exit_code == 0 and "forgot site a: 3 epochs removed" in done.stdout
    with open_store(db) as store:
        assert store.site_ids() == ["b"]
    # Its file is no longer known: ingesting it again stores it again.
    again = _run("ingest", "--db", str(db), "--model", "none", str(tmp_path / "a"))
    assert again.exit_code == 0 and "3 epochs stored" in again.stdout
