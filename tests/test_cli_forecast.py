"""``gprwarn forecast`` and the epochs to CRITICAL that ``gprwarn status`` shows."""

from __future__ import annotations

import json
import re

import pytest
from click.testing import CliRunner
from monitor_sites import site_survey

from gprwarn.cli import main
from gprwarn.cli.forecast import JSON_KEYS
from gprwarn.site.status import STATUS_KEYS
from gprwarn.store import open_store
from gprwarn.survey import write_survey

#: Quiet for five epochs, then closing: WARNING at the last of them (rules alone).
WARNING_SITE = (0, 0, 0, 0, 0, 0.02, 0.04, 0.07, 0.11)
CLOSING = (0.0, 0.0, 0.01, 0.02, 0.05, 0.1, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2)


def _run(*args: str):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


@pytest.fixture(scope="module")
def sites(tmp_path_factory):
    """A quiet site (OK), a WARNING one, a CRITICAL one and one of 3 epochs (WARNING)."""
    root = tmp_path_factory.mktemp("sites")
    surveys = {
        "quiet": [0.0] * 7,
        "warn": WARNING_SITE,
        "crit": CLOSING,
        "short": (0, 0, 0.3),
    }
    for name, conv in surveys.items():
        write_survey(site_survey(site_id=name, convergence=conv), root / f"{name}.nc")
    db = root / "db.sqlite"
    result = _run("ingest", "--db", str(db), "--model", "none", str(root))
    assert result.exit_code == 0, result.output
    levels = {
        r["site_id"]: r["level"]
        for r in json.loads(_run("status", "--db", str(db), "--json").stdout)
    }
    assert levels == {"quiet": "OK", "warn": "WARNING", "crit": "CRITICAL", "short": "WARNING"}
    return db


def _forecast(db, site: str, *args: str) -> dict:
    result = _run("forecast", "--db", str(db), site, "--json", *args)
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_forecast_json_has_its_keys_and_one_step_an_epoch(sites):
    out = _forecast(sites, "warn")
    assert list(out) == list(JSON_KEYS)
    assert out["site_id"] == "warn" and out["source"] == "stored"
    assert out["epochs"] == len(WARNING_SITE) and out["level_now"] == "WARNING"
    assert [s["step"] for s in out["steps"]] == [1, 2, 3, 4, 5]
    assert set(out["methods"]) == {"lssvm", "inverse_velocity", "naive", "combination"}
    for step in out["steps"]:
        bound = step["features"]["h1_longest_length"]
        assert bound["low"] <= bound["value"] <= bound["high"]
        assert step["level"] in ("OK", "WARNING", "CRITICAL", "UNKNOWN")
    assert out["critical_in"] is None or 1 <= out["critical_in"] <= 5


def test_other_steps_are_computed_and_agree_with_the_stored_forecast(sites):
    stored = _forecast(sites, "warn")
    fewer = _forecast(sites, "warn", "--steps", "3")
    more = _forecast(sites, "warn", "--steps", "7")
    assert fewer["source"] == more["source"] == "computed"
    assert [len(x["steps"]) for x in (fewer, more)] == [3, 7]
    # A recursive forecast: its first steps do not depend on how far it looks.
    assert fewer["steps"] == stored["steps"][:3]
    assert more["steps"][:5] == stored["steps"]


def test_a_critical_site_is_critical_in_0_and_a_short_one_has_too_few_epochs(sites):
    crit = _forecast(sites, "crit")
    assert (crit["critical_in"], crit["method"]) == (0, "observed")
    short = _forecast(sites, "short")
    assert short["steps"] == []  # no LS-SVM table below 6 epochs
    assert short["methods"]["lssvm"]["reason"] == "too few epochs (3 stored, 6 needed)"
    assert short["methods"]["lssvm"]["critical_in"] is None
    assert short["critical_in"] == short["methods"]["naive"]["critical_in"]


def test_forecast_table_names_the_answer_and_each_method(sites):
    result = _run("forecast", "--db", str(sites), "warn")
    assert result.exit_code == 0
    lines = result.stdout.splitlines()
    assert lines[0].startswith("site warn: latest epoch") and "stored at ingest" in lines[0]
    assert len([line for line in lines if re.match(r"^\s+[1-5]  2026-", line)]) == 5
    assert any(line.startswith("critical in: ") for line in lines)
    for label in ("LS-SVM", "inverse velocity", "naive last trend"):
        assert any(line.startswith(f"  {label}: ") for line in lines)


def test_forecast_of_an_unknown_site_is_one_line_and_exit_1(sites):
    result = CliRunner().invoke(main, ["forecast", "--db", str(sites), "nowhere"])
    assert result.exit_code == 1
    assert result.output.strip() == "gprwarn forecast: site 'nowhere' is not in the store"


def test_status_gives_the_stored_epochs_to_critical_of_a_warning_site(sites):
    rows = {
        r["site_id"]: r for r in json.loads(_run("status", "--db", str(sites), "--json").stdout)
    }
    assert all(list(r) == list(STATUS_KEYS) for r in rows.values())
    stored = _forecast(sites, "warn")
    assert rows["warn"]["critical_in"] == stored["critical_in"]
    assert rows["warn"]["forecast"]
    assert (rows["crit"]["critical_in"], rows["crit"]["forecast"]) == (0, "CRITICAL now")
    short = _forecast(sites, "short")
    assert rows["short"]["critical_in"] == short["critical_in"]
    assert (rows["quiet"]["critical_in"], rows["quiet"]["forecast"]) == (None, None)
    text = _run("status", "--db", str(sites), "warn").stdout
    assert f"; forecast: {rows['warn']['forecast']}" in text


def test_status_shows_a_stored_number_and_never_a_pending_one(sites, tmp_path):
    import shutil

    db = tmp_path / "copy.sqlite"
    shutil.copy(sites, db)
    with open_store(db) as store:
        latest = store.latest(["warn"])[0]
        forecast = dict(latest.forecast, critical_in=2, low=1, high=4, method="lssvm")
        with store.transaction("warn"):
            store.set_forecast("warn", latest.time_ns, forecast)
    (row,) = json.loads(_run("status", "--db", str(db), "--json", "warn").stdout)
    assert (row["critical_in"], row["forecast"]) == (2, "CRITICAL in 2 epochs (1-4), LS-SVM")
    perf = _run("status", "--db", str(db), "--perfdata", "warn").stdout.split(" | ")[1]
    assert perf.rstrip().endswith("'warn critical_in'=2;;;0;")
    with open_store(db) as store:
        with store.transaction("warn"):
            store.set_forecast("warn", latest.time_ns, {"pending": "x"})
    (row,) = json.loads(_run("status", "--db", str(db), "--json", "warn").stdout)
    assert (row["critical_in"], row["forecast"]) == (None, "no forecast")
    perf = _run("status", "--db", str(db), "--perfdata", "warn").stdout.split(" | ")[1]
    assert perf.rstrip().endswith("'warn critical_in'=U;;;0;")
