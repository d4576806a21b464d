"""Prometheus metrics: ``gprwarn status --openmetrics``, ``gprwarn export-metrics`` and
:mod:`gprwarn.site.metrics`.

The text is read back with ``prometheus_client``'s own parsers (the 0.0.4 text
format's and the strict OpenMetrics 1.0 one), and, where Debian's
``prometheus-node-exporter`` is installed, by a real node_exporter's textfile
collector; every value is checked against ``gprwarn status --json`` of the
same store, mapped by the rules docs/MONITORING.md states.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import json
import math
import os
import shutil
import socket
import subprocess
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from monitor_sites import site_survey
from prometheus_client.openmetrics.parser import (
    text_string_to_metric_families as openmetrics_families,
)
from prometheus_client.parser import text_string_to_metric_families

import gprwarn
from gprwarn.cli import main
from gprwarn.site.metrics import metrics_text
from gprwarn.site.status import blank_status
from gprwarn.store import open_store
from gprwarn.survey import write_survey

CLOSING = (0.0, 0.0, 0.01, 0.02, 0.05, 0.1, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2)
#: Every character a survey file's site id may hold that the format must escape or keep.
ODD_ID = 'tunnel "A" \\ 7, {x} é \' # \\n'
LEVEL_CODES = {"OK": 0, "WARNING": 1, "CRITICAL": 2, "UNKNOWN": 3}


def _run(*args: str):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def _gappy_survey():
    """A quiet site whose latest epoch keeps 3 of its 42 region blocks: not usable."""
    survey = site_survey(site_id="gappy", convergence=[0.0] * 4)
    positions = survey.positions.copy()
    near = np.argsort(np.linalg.norm(positions[0], axis=1))
    positions[3, near[3:]] = np.nan
    return dataclasses.replace(survey, positions=positions)


@pytest.fixture(scope="module")
def survey_dir(tmp_path_factory) -> Path:
    """Files of five sites: OK, WARNING, CRITICAL, an unusable latest epoch, an odd id."""
    root = tmp_path_factory.mktemp("surveys")
    for name, survey in {
        "quiet": site_survey(site_id="quiet", convergence=[0.0] * 4),
        "warn": site_survey(site_id="warn", convergence=(0, 0, 0.3)),
        "crit": site_survey(site_id="crit", convergence=CLOSING),
        "gappy": _gappy_survey(),
        "odd": site_survey(site_id=ODD_ID, convergence=[0.0] * 3),
    }.items():
        write_survey(survey, root / f"{name}.nc")
    return root


def _ingest(db: str, survey_dir: Path) -> str:
    result = _run("ingest", "--quiet", "--db", db, "--model", "none", str(survey_dir))
    assert result.exit_code == 0, result.output
    return db


@pytest.fixture(scope="module")
def db(survey_dir, tmp_path_factory) -> str:
    """The five sites in an SQLite store."""
    return _ingest(str(tmp_path_factory.mktemp("store") / "s.sqlite"), survey_dir)


def _parse(text: str) -> dict[str, dict[str, float]]:
    """metric name -> {site (or version): value}, by the 0.0.4 parser, with its checks."""
    out: dict[str, dict[str, float]] = {}
    for family in text_string_to_metric_families(text):
        assert family.type == "gauge" and family.documentation, family.name
        assert family.name.startswith("gprwarn_") and family.name not in out
        samples = out.setdefault(family.name, {})
        for sample in family.samples:
            assert sample.name == family.name and sample.timestamp is None
            key = "version" if family.name == "gprwarn_info" else "site"
            assert set(sample.labels) == {key}  # nothing high-cardinality
            assert sample.labels[key] not in samples  # no sample repeats
            samples[sample.labels[key]] = sample.value
    return out


def _unix_s(iso: str) -> float:
    """An ISO 8601 UTC time as Unix seconds, by numpy (not by gprwarn's formatting)."""
    ns = np.datetime64(iso.removesuffix("Z"), "ns").astype(np.int64)
    return int(ns) / 1e9


def _expected(row: dict[str, Any]) -> dict[str, float | None]:
    """What docs/MONITORING.md says each metric of a status --json row is (None: no sample)."""
    judged = row["usable"] is True
    latest = row["latest_epoch"]
    return {
        "gprwarn_level": LEVEL_CODES[row["level"]],
        "gprwarn_usable": None if row["usable"] is None else int(row["usable"]),
        "gprwarn_h1_longest_length_metres": row["h1_longest_length"] if judged else None,
        "gprwarn_reference_h1_longest_length_metres": row["reference_h1_longest_length"],
        "gprwarn_h1_drop_ratio": row["relative_drop"],
        "gprwarn_noise_band_low_ratio": row["noise_band_low"],
        "gprwarn_noise_band_high_ratio": row["noise_band_high"],
        "gprwarn_critical_drop_ratio": row["critical_drop"],
        "gprwarn_h1_bars": row["h1_count"] if judged else None,
        "gprwarn_undetected_blocks": row["n_missing"],
        "gprwarn_region_blocks": row["n_region"],
        "gprwarn_latest_epoch_timestamp_seconds": None if latest is None else _unix_s(latest),
        "gprwarn_critical_in_epochs": row.get("critical_in"),
    }


def _check_against_json(text: str, rows: list[dict[str, Any]]) -> None:
    metrics = _parse(text)
    assert metrics.pop("gprwarn_info") == {gprwarn.__version__: 1}
    expected = {r["site_id"]: _expected(r) for r in rows}
    assert set(metrics) == set(next(iter(expected.values())))  # every family, even empty
    for name, samples in metrics.items():
        want = {site: e[name] for site, e in expected.items() if e[name] is not None}
        assert samples == want, name  # exact: the text is each float's shortest repr
        assert not any(math.isnan(v) for v in samples.values())


def test_every_value_is_the_status_json_s(store_url, survey_dir, tmp_path):
    """Both backends: the metrics say what ``status --json`` says, site by site."""
    _ingest(store_url, survey_dir)
    for options in ([], ["--max-age", "1d", "--stale-level", "unknown"]):
        rows = json.loads(_run("status", "--db", store_url, "--json", *options).stdout)
        assert {r["level"] for r in rows} == (
            {"UNKNOWN"} if options else {"OK", "WARNING", "CRITICAL", "UNKNOWN"}
        )
        by_site = {r["site_id"]: r for r in rows}
        assert by_site["gappy"]["usable"] is False and by_site["gappy"]["h1_count"] is not None
        printed = _run("status", "--db", store_url, "--openmetrics", *options)
        _check_against_json(printed.stdout, rows)
        # the same values by OpenMetrics 1.0's strict parser (it requires the "# EOF")
        strict = {
            f.name: {next(iter(s.labels.values())): s.value for s in f.samples}
            for f in openmetrics_families(printed.stdout)
        }
        assert strict == _parse(printed.stdout)
        file = tmp_path / "g.prom"
        done = _run("export-metrics", "--db", store_url, str(file), *options)
        assert done.exit_code == 0 and done.output == ""
        assert file.read_text() == printed.stdout
        file.unlink()


def test_named_sites_an_unknown_one_and_one_named_twice(db):
    rows = json.loads(_run("status", "--db", db, "--json", "warn", "nowhere").stdout)
    text = _run("status", "--db", db, "--openmetrics", "warn", "nowhere", "warn").stdout
    _check_against_json(text, rows)  # warn once; nowhere: its level (3) and nothing else
    assert _parse(text)["gprwarn_level"] == {"warn": 1, "nowhere": 3}


def test_odd_site_ids_are_escaped_and_read_back_exactly(db):
    metrics = _parse(_run("status", "--db", db, "--openmetrics").stdout)
    assert ODD_ID in metrics["gprwarn_level"] and metrics["gprwarn_level"][ODD_ID] == 0
    # ids no survey file may carry (line breaks, control characters), as an older store might
    ids = ["a\nb", "back\\slash", 'q"uote', "a\\nb", "}{,=", "tab\tcr\r", "ü 東京", "\\"]
    rows = [blank_status(i, "UNKNOWN", "x") for i in ids]
    text = metrics_text(rows, 'v"1\\')
    assert _parse(text)["gprwarn_level"] == dict.fromkeys(ids, 3)
    assert _parse(text)["gprwarn_info"] == {'v"1\\': 1}
    strict = next(f for f in openmetrics_families(text) if f.name == "gprwarn_level")
    assert sorted(s.labels["site"] for s in strict.samples) == sorted(ids)
    assert len([line for line in text.splitlines() if line.startswith("gprwarn_level")]) == 8


def test_critical_in_is_exported_when_a_number_and_no_sample_otherwise():
    """Forecasts (issue #15) add ``critical_in`` to the status rows: a number or None."""
    rows = [blank_status(s, "OK", "") for s in ("soon", "never", "before")]
    rows[0]["critical_in"], rows[1]["critical_in"] = 4.5, None  # "before": no such key
    assert _parse(metrics_text(rows, "0"))["gprwarn_critical_in_epochs"] == {"soon": 4.5}


def test_exit_codes_follow_status_and_export_metrics_exits_0(db, tmp_path):
    for args in (["quiet"], ["warn"], ["crit"], ["gappy"], ["nowhere"], []):
        plain = _run("status", "--db", db, *args).exit_code
        assert _run("status", "--db", db, "--openmetrics", *args).exit_code == plain
    assert _run("status", "--db", db).exit_code == 2  # a CRITICAL site: and yet
    file = tmp_path / "g.prom"
    assert _run("export-metrics", "--db", db, str(file)).exit_code == 0
    both = _run("status", "--db", db, "--openmetrics", "--json")
    assert both.exit_code == 3 and both.stdout.startswith("UNKNOWN: gprwarn status:")
    bad_age = _run("export-metrics", "--db", db, str(file), "--max-age", "soon")
    assert bad_age.exit_code == 2 and "soon" in bad_age.output


def test_empty_and_missing_stores(tmp_path):
    empty = str(tmp_path / "empty.sqlite")
    with open_store(empty):
        pass
    printed = _run("status", "--db", empty, "--openmetrics")
    assert printed.exit_code == 3  # status: an empty store is UNKNOWN
    assert _parse(printed.stdout)["gprwarn_level"] == {}  # no site: no sample, valid text
    file = tmp_path / "g.prom"
    assert _run("export-metrics", "--db", empty, str(file)).exit_code == 0
    assert file.read_text() == printed.stdout
    missing = _run("status", "--db", str(tmp_path / "nope.sqlite"), "--openmetrics")
    # nothing a scraper could take for the truth on stdout; the reason on stderr
    assert (missing.exit_code, missing.stdout) == (3, "")
    assert missing.stderr.startswith("UNKNOWN: gprwarn status: no such store")


# ------------------------------------------------------------------ the atomic write


def test_the_file_is_replaced_whole_after_fsync(db, tmp_path, monkeypatch):
    file = tmp_path / "g.prom"
    file.write_text("# the old metrics\n")
    fsynced: list[str] = []
    seen: dict[str, Any] = {}
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        fsynced.append(os.readlink(f"/proc/self/fd/{fd}"))
        real_fsync(fd)

    def replace(src: str, dst: str) -> None:
        # At the rename: the target still old, the temporary file complete and on disk.
        seen.update(src=Path(src), old=Path(dst).read_text(), new=Path(src).read_text())
        seen["fsynced"] = str(Path(src).resolve()) in fsynced
        real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    assert _run("export-metrics", "--db", db, str(file)).exit_code == 0
    assert seen["old"] == "# the old metrics\n" and seen["fsynced"]
    assert seen["new"] == file.read_text() and seen["new"].endswith("# EOF\n")
    assert seen["src"].parent == tmp_path  # same directory: a rename, not a copy
    assert seen["src"].name.startswith(".") and not seen["src"].name.endswith(".prom")
    assert str(tmp_path.resolve()) in fsynced  # the rename itself flushed
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.prom"]


def test_a_failed_write_leaves_the_old_file_and_no_temporary_one(db, tmp_path, monkeypatch):
    file = tmp_path / "g.prom"
    assert _run("export-metrics", "--db", db, str(file)).exit_code == 0
    before = file.read_bytes()

    def full_disk(fd: int) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full_disk)
    failed = _run("export-metrics", "--db", db, str(file), "quiet")
    assert failed.exit_code == 1
    assert failed.stderr == f"gprwarn export-metrics: {file}: No space left on device\n"
    monkeypatch.undo()
    assert file.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.prom"]
    unread = _run("export-metrics", "--db", str(tmp_path / "nope.sqlite"), str(file))
    assert unread.exit_code == 1 and unread.stderr.startswith("gprwarn export-metrics: no such")
    assert file.read_bytes() == before
    nowhere = _run("export-metrics", "--db", db, str(tmp_path / "no" / "g.prom"))
    missing_dir = tmp_path / "no" / "g.prom"
    assert nowhere.stderr == f"gprwarn export-metrics: {missing_dir}: No such file or directory\n"


def test_the_file_is_readable_as_umask_allows(db, tmp_path):
    """Not mkstemp's 0600: node_exporter runs as another user."""
    old = os.umask(0o027)
    try:
        assert _run("export-metrics", "--db", db, str(tmp_path / "g.prom")).exit_code == 0
    finally:
        os.umask(old)
    assert (tmp_path / "g.prom").stat().st_mode & 0o777 == 0o640


# ------------------------------------------------------------------ a real node_exporter

NODE_EXPORTER = shutil.which("prometheus-node-exporter") or shutil.which("node_exporter")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def _node_exporter(directory: Path) -> Iterator[str]:
    port = _free_port()
    process = subprocess.Popen(
        [
            str(NODE_EXPORTER),
            "--collector.disable-defaults",
            "--collector.textfile",
            f"--collector.textfile.directory={directory}",
            f"--web.listen-address=127.0.0.1:{port}",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        url = f"http://127.0.0.1:{port}/metrics"
        deadline = time.monotonic() + 20
        while True:
            try:
                with urllib.request.urlopen(url, timeout=5):
                    break
            except OSError:
                if time.monotonic() > deadline or process.poll() is not None:
                    raise
                time.sleep(0.1)
        yield url
    finally:
        process.kill()
        process.wait(timeout=10)


@pytest.mark.skipif(
    NODE_EXPORTER is None,
    reason="no node_exporter (Debian: apt-get install prometheus-node-exporter)",
)
def test_node_exporter_s_textfile_collector_reads_the_file(db, tmp_path):
    rows = json.loads(_run("status", "--db", db, "--json").stdout)
    assert _run("export-metrics", "--db", db, str(tmp_path / "gprwarn.prom")).exit_code == 0
    # and a file of ids no survey may hold, as an older store might
    odd = [blank_status(i, "UNKNOWN", "x") for i in ("a\nb", 'q"\\', "tab\tx")]
    (tmp_path / "odd.prom").write_text(metrics_text(odd, "0").replace("gprwarn_", "odd_"))
    with _node_exporter(tmp_path) as url, urllib.request.urlopen(url, timeout=10) as page:
        scraped = page.read().decode()
    families = {f.name: f for f in text_string_to_metric_families(scraped)}
    assert families["node_textfile_scrape_error"].samples[0].value == 0
    mtimes = {s.labels["file"] for s in families["node_textfile_mtime_seconds"].samples}
    assert {Path(f).name for f in mtimes} == {"gprwarn.prom", "odd.prom"}
    got = {
        name: {next(iter(s.labels.values())): s.value for s in family.samples}
        for name, family in families.items()
        if name.startswith("gprwarn_")
    }
    assert got.pop("gprwarn_info") == {gprwarn.__version__: 1}
    # node_exporter passes families with samples on, each value as written
    expected = {r["site_id"]: _expected(r) for r in rows}
    want = {
        name: {s: e[name] for s, e in expected.items() if e[name] is not None}
        for name in next(iter(expected.values()))
    }
    assert got == {name: samples for name, samples in want.items() if samples}
    odd_levels = {s.labels["site"] for s in families["odd_level"].samples}
    assert odd_levels == {"a\nb", 'q"\\', "tab\tx"}


# ------------------------------------------------------------------ the documented alert rules

PROMTOOL = shutil.which("promtool")
MONITORING = Path(__file__).resolve().parent.parent / "docs" / "MONITORING.md"


def _documented_rules() -> str:
    text = MONITORING.read_text()
    section = text[text.index("\n## Prometheus\n") :]
    return section[
        section.index("```yaml\n") + 8 : section.index("\n```", section.index("```yaml"))
    ]


@pytest.mark.skipif(PROMTOOL is None, reason="no promtool (Debian: apt-get install prometheus)")
def test_the_documented_alert_rules_fire_on_the_exported_metrics(db, tmp_path):
    """docs/MONITORING.md's rules, by promtool on a file export-metrics wrote."""
    import yaml  # PyYAML: the test extra has it through distributed

    rules = tmp_path / "rules.yml"
    rules.write_text(_documented_rules())
    checked = subprocess.run([PROMTOOL, "check", "rules", str(rules)], capture_output=True)
    assert checked.returncode == 0, checked.stdout + checked.stderr
    file = tmp_path / "gprwarn.prom"
    assert _run("export-metrics", "--db", db, str(file)).exit_code == 0
    # the file's samples, constant for 8 h; the file itself last written at time 0
    series = [
        {"series": line.rsplit(" ", 1)[0], "values": f"{line.rsplit(' ', 1)[1]}x480"}
        for line in file.read_text().splitlines()
        if line.startswith("gprwarn_level")
    ]
    series.append({"series": f'node_textfile_mtime_seconds{{file="{file}"}}', "values": "0x480"})
    levels = _parse(file.read_text())["gprwarn_level"]
    documented = {r["alert"]: r for r in yaml.safe_load(rules.read_text())["groups"][0]["rules"]}

    def fired(alert: str, labels: dict[str, str]) -> dict[str, Any]:
        rule = documented[alert]
        summary = rule["annotations"]["summary"].replace(
            "{{ $labels.site }}", labels.get("site", "")
        )
        return {
            "exp_labels": {**labels, **rule["labels"]},
            "exp_annotations": {"summary": summary},
        }

    cases = []
    for alert, code in {"TunnelWarning": 1, "TunnelCritical": 2, "TunnelUnknown": 3}.items():
        sites = sorted(s for s, v in levels.items() if v == code)
        assert sites, alert  # the store has a site of each level
        alerts = [fired(alert, {"site": s}) for s in sites]
        cases.append({"eval_time": "7h", "alertname": alert, "exp_alerts": alerts})
    cases.append({"eval_time": "2h", "alertname": "TunnelUnknown", "exp_alerts": []})  # for: 6h
    stale = fired("GprwarnMetricsStale", {"file": str(file)})
    cases.append({"eval_time": "7h", "alertname": "GprwarnMetricsStale", "exp_alerts": [stale]})
    cases.append({"eval_time": "30m", "alertname": "GprwarnMetricsStale", "exp_alerts": []})
    test = {
        "rule_files": [str(rules)],
        "evaluation_interval": "1m",
        "tests": [{"interval": "1m", "input_series": series, "alert_rule_test": cases}],
    }
    (tmp_path / "test.yml").write_text(yaml.safe_dump(test))
    done = subprocess.run(
        [PROMTOOL, "test", "rules", str(tmp_path / "test.yml")], capture_output=True, text=True
    )
    assert done.returncode == 0, done.stdout + done.stderr
