"""``gprwarn ingest`` as an operator runs it: Ctrl-C, kill, exit codes, quiet, summary, cron.

The process tests run ``python -m gprwarn`` in its own session and send it
real signals; every wait is bounded, and whatever a test started is killed at
its end, by its process group, should it still be there.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from click.testing import CliRunner
from monitor_sites import one_epoch, site_survey

from gprwarn.cli import main
from gprwarn.store import open_store
from gprwarn.survey import Survey, write_survey

ROOT = Path(__file__).resolve().parent.parent
PROC = Path("/proc/self/stat").exists()
LEVELS = ("OK", "WARNING", "CRITICAL", "UNKNOWN")
#: Files in the batch the signal tests interrupt: enough that it is still running.
N_BATCH = 80


def _run(*args: str, env: dict | None = None):
    return CliRunner().invoke(main, list(args), env=env, catch_exceptions=False)


def _one_epoch_files(directory: Path, n: int, site_id: str = "k") -> list[Path]:
    survey = site_survey(site_id=site_id, convergence=[0.0] * n)
    return [write_survey(one_epoch(survey, i), directory / f"e{i:03d}.nc") for i in range(n)]


@pytest.fixture(scope="module")
def batch(tmp_path_factory) -> Path:
    """One-epoch files of one site: a batch that takes a few seconds to ingest."""
    directory = tmp_path_factory.mktemp("batch")
    _one_epoch_files(directory, N_BATCH)
    return directory


def _group_alive(pgid: int) -> list[int]:
    """The live (not zombie) processes of a process group, from /proc."""
    alive = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        state, _ppid, pgrp = stat.rsplit(")", 1)[1].split()[:3]
        if int(pgrp) == pgid and state not in ("Z", "X"):
            alive.append(int(entry.name))
    return alive


def _gone(pgid: int, limit_s: float = 30) -> bool:
    """Whether every process of the group has ended, waiting up to ``limit_s``."""
    deadline = time.monotonic() + limit_s
    while _group_alive(pgid):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


#: ``gprwarn ingest`` as a terminal starts it: with Ctrl-C's default action. A test
#: run launched in the background of a script (``cmd &``) inherits SIGINT ignored, and a
#: Python started so keeps ignoring it, as every Unix program does: then Ctrl-C never
#: reaches the ingest, which is right for it and no test of Ctrl-C.
_AS_FROM_A_TERMINAL = (
    "import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "sys.argv[0] = 'gprwarn'; runpy.run_module('gprwarn', run_name='__main__')"
)


class _Ingest:
    """``python -m gprwarn ingest ...`` in a session of its own, output to files."""

    def __init__(self, tmp: Path, *args: str):
        self.out, self.err = tmp / "stdout.txt", tmp / "stderr.txt"
        with open(self.out, "w") as out, open(self.err, "w") as err:
            # Files, not pipes: a child that outlived its parent would hold a pipe open.
            self.proc = subprocess.Popen(
                [sys.executable, "-c", _AS_FROM_A_TERMINAL, "ingest", *args],
                stdout=out,
                stderr=err,
                start_new_session=True,
            )

    def wait_for_epochs(self, db: Path, n: int, limit_s: float = 90) -> None:
        deadline = time.monotonic() + limit_s
        while time.monotonic() < deadline and self.proc.poll() is None:
            time.sleep(0.01)
            try:
                with sqlite3.connect(db, timeout=5) as conn:
                    if conn.execute("SELECT count(*) FROM epochs").fetchone()[0] >= n:
                        return
            except sqlite3.OperationalError:
                pass  # not created yet
        raise AssertionError(f"fewer than {n} epochs stored: {self.err.read_text()}")

    def stdout(self) -> str:
        return self.out.read_text()

    def stderr(self) -> str:
        return self.err.read_text()

    def kill_leftovers(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=30)
        if PROC and _group_alive(self.proc.pid):
            os.killpg(self.proc.pid, signal.SIGKILL)


@pytest.fixture
def launched() -> Iterator[list[_Ingest]]:
    started: list[_Ingest] = []
    yield started
    for run in started:
        run.kill_leftovers()


def _stored_files(db: Path) -> set[str]:
    with sqlite3.connect(db) as conn:
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        epochs = {row[0] for row in conn.execute("SELECT source FROM epochs")}
        files = {row[0] for row in conn.execute("SELECT path FROM files")}
    assert epochs == files  # every file stored whole: its epochs and its record
    return files


# ---------------------------------------------------------------- Ctrl-C and kill


#: One at a time is the simpler path, and costs seconds more: with the slow tests.
JOBS = [pytest.param(1, marks=pytest.mark.slow), 2]


@pytest.mark.parametrize("jobs", JOBS)
def test_ctrl_c_stops_the_batch_reports_what_was_stored_and_exits_130(
    tmp_path, batch, launched, jobs
):
    """A terminal's Ctrl-C: SIGINT to the whole process group, workers included."""
    db = tmp_path / "db.sqlite"
    run = _Ingest(tmp_path, "--jobs", str(jobs), "--db", str(db), str(batch))
    launched.append(run)
    run.wait_for_epochs(db, 5)
    os.killpg(run.proc.pid, signal.SIGINT)
    assert run.proc.wait(timeout=60) == 130, run.stderr()
    *lines, summary = run.stdout().splitlines()
    assert all(line.startswith("stored ") for line in lines)
    reported = {line.removeprefix("stored ").split(": site ")[0] for line in lines}
    stored = _stored_files(db)
    assert reported == stored  # every file stored was reported, and only those
    assert 5 <= len(stored) < N_BATCH  # it stopped, rather than ingesting the rest
    assert summary.startswith(f"{N_BATCH} files: {len(stored)} stored ({len(stored)} new epochs)")
    assert f"{N_BATCH - len(stored)} not ingested (interrupted)" in summary
    assert "Traceback" not in run.stderr() and "Aborted" not in run.stderr()
    if PROC:  # no worker, fork server or tracker left (they go within moments of it)
        assert _gone(run.proc.pid)


@pytest.mark.skipif(not PROC, reason="reads the process table from /proc")
def test_sigkill_of_the_parent_leaves_no_worker_fork_server_or_tracker(tmp_path, batch, launched):
    db = tmp_path / "db.sqlite"
    run = _Ingest(tmp_path, "--jobs", "2", "--db", str(db), str(batch))
    launched.append(run)
    run.wait_for_epochs(db, 5)
    group = run.proc.pid
    assert len(_group_alive(group)) >= 4  # parent, tracker, fork server, workers
    os.kill(run.proc.pid, signal.SIGKILL)  # the parent alone
    assert run.proc.wait(timeout=30) == -signal.SIGKILL
    assert _gone(group)
    stored = _stored_files(db)  # sound, each file whole
    assert 5 <= len(stored) < N_BATCH


# ---------------------------------------------------------------- exit codes


def test_exit_codes_rejected_usage_and_store(tmp_path):
    good = write_survey(site_survey(site_id="g", convergence=[0.0] * 3), tmp_path / "g.nc")
    db = tmp_path / "db.sqlite"
    assert _run("ingest", "--db", str(db), str(good)).exit_code == 0
    assert _run("ingest", "--db", str(db), str(tmp_path / "nope.nc")).exit_code == 1
    assert _run("ingest", "--db", str(db), "--jobs", "0", str(good)).exit_code == 2
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"not a database at all" * 200)
    store = _run("ingest", "--db", str(junk), str(good))
    assert store.exit_code == 3
    assert store.stderr.startswith(f"gprwarn ingest: {junk}: not a usable gprwarn store")


def test_an_internal_error_in_the_parent_is_one_line_and_exit_4(tmp_path, monkeypatch):
    import gprwarn.site.ingest

    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(gprwarn.site.ingest, "ingest_paths", broken)
    good = write_survey(site_survey(site_id="g", convergence=[0.0] * 3), tmp_path / "g.nc")
    result = _run("ingest", "--db", str(tmp_path / "db.sqlite"), str(good))
    assert result.exit_code == 4
    lines = result.stderr.splitlines()
    assert lines[0] == "gprwarn ingest: internal error (a bug in gprwarn): RuntimeError: boom"
    assert "Traceback" not in result.stderr


#: Makes ingest_file raise for one file, in every process of the run: the parent,
#: the fork server (and so its workers). Loaded by Python at start-up.
BREAK_ONE_FILE = """
import os
if os.environ.get("BREAK_FILE"):
    import gprwarn.site.ingest as ingest

    real = ingest.ingest_file

    def ingest_file(store, path, **kwargs):
        if os.path.basename(os.fspath(path)) == os.environ["BREAK_FILE"]:
            return 1 / 0
        return real(store, path, **kwargs)

    ingest.ingest_file = ingest_file
"""


@pytest.mark.parametrize("jobs", JOBS)
def test_a_bug_met_on_one_file_is_one_line_the_rest_is_stored_and_exit_4(tmp_path, jobs):
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(BREAK_ONE_FILE)
    files = tmp_path / "files"
    for i in range(3):
        write_survey(site_survey(site_id=f"s{i}", convergence=[0.0] * 3), files / f"s{i}.nc")
    db = tmp_path / "db.sqlite"
    path = os.pathsep.join([str(hook), str(ROOT), os.environ.get("PYTHONPATH", "")])
    args = ["ingest", "--jobs", str(jobs), "--db", str(db), str(files)]
    done = subprocess.run(
        [sys.executable, "-m", "gprwarn", *args],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONPATH": path, "BREAK_FILE": "s1.nc"},
    )
    assert done.returncode == 4, done.stderr
    assert "Traceback" not in done.stderr
    errors = [line for line in done.stderr.splitlines() if "internal error" in line]
    assert errors == [
        f"gprwarn ingest: {files / 's1.nc'}: internal error (a bug in gprwarn): "
        "ZeroDivisionError: division by zero; nothing of this file was stored"
    ]
    with open_store(db) as store:
        assert store.site_ids() == ["s0", "s2"]
    assert "3 files: 2 stored (6 new epochs), 0 unchanged, 0 rejected, 1 failed" in done.stdout


# ---------------------------------------------------------------- quiet and the summary


def test_quiet_is_silent_when_nothing_was_stored_or_rejected(tmp_path):
    good = write_survey(site_survey(site_id="g", convergence=[0.0] * 3), tmp_path / "in" / "g.nc")
    db = str(tmp_path / "db.sqlite")
    first = _run("ingest", "--quiet", "--db", db, str(tmp_path / "in"))
    assert first.exit_code == 0 and first.stdout.startswith("1 file: 1 stored (3 new epochs)")
    again = _run("ingest", "--quiet", "--db", db, str(tmp_path / "in"))
    assert (again.exit_code, again.stdout, again.stderr) == (0, "", "")
    (tmp_path / "empty").mkdir()
    empty = _run("ingest", "--quiet", "--db", db, str(tmp_path / "empty"))
    assert (empty.exit_code, empty.stdout, empty.stderr) == (0, "", "")
    rejected = _run("ingest", "--quiet", "--db", db, str(good), str(tmp_path / "nope.nc"))
    assert rejected.exit_code == 1
    assert rejected.stderr.startswith("REJECTED ") and "nope.nc" in rejected.stderr
    assert "2 files: 0 stored (0 new epochs), 1 unchanged, 1 rejected" in rejected.stdout


def test_summary_counts_what_was_written_with_plurals(tmp_path):
    db = str(tmp_path / "db.sqlite")
    full = site_survey(site_id="r", convergence=[0.0] * 3)
    whole = write_survey(full, tmp_path / "whole.nc")
    one = write_survey(site_survey(site_id="one", convergence=[0.0]), tmp_path / "one.nc")
    assert (
        "1 file: 1 stored (1 new epoch), 0 unchanged"
        in _run("ingest", "--db", db, str(one)).stdout
    )
    assert "1 file: 1 stored (3 new epochs)" in _run("ingest", "--db", db, str(whole)).stdout
    # Other bytes, epochs all stored already (as when a concurrent process got there first).
    part = Survey(
        site_id="r",
        times=full.times[:2],
        block_ids=full.block_ids,
        positions=full.positions[:2],
        position_sigma=full.position_sigma,
        events=full.events[:2],
        opening=full.opening,
    )
    subset = _run("ingest", "--db", db, str(write_survey(part, tmp_path / "part.nc")))
    assert "1 file: 0 stored (0 new epochs), 1 unchanged, 0 rejected" in subset.stdout
    # The same epochs measured again: replaced, not new.
    redone = write_survey(
        site_survey(site_id="r", convergence=[0.0] * 3, seed=7), tmp_path / "re.nc"
    )
    replaced = _run("ingest", "--replace", "--db", db, str(redone))
    assert "1 file: 1 stored (0 new epochs, 3 replaced), 0 unchanged" in replaced.stdout
    same = _run("ingest", "--replace", "--db", db, str(redone))
    assert "1 file: 0 stored (0 new epochs), 1 unchanged" in same.stdout


def test_skipped_entries_are_counted_and_listed_when_asked(tmp_path):
    incoming = tmp_path / "in"
    write_survey(site_survey(site_id="g", convergence=[0.0]), incoming / "G.NC")
    (incoming / "notes.txt").write_text("radar crew notes")
    (incoming / ".partial.nc").write_bytes(b"")
    db = str(tmp_path / "db.sqlite")
    plain = _run("ingest", "--db", db, str(incoming))
    assert plain.exit_code == 0
    assert plain.stdout.splitlines()[-1].endswith("; 2 other entries skipped (-v lists)")
    verbose = _run("ingest", "-v", "--db", db, str(incoming))
    assert f"skipped {incoming / '.partial.nc'}: hidden file" in verbose.stdout
    assert f"skipped {incoming / 'notes.txt'}: not a survey file (*.nc, *.nc4)" in verbose.stdout


# ---------------------------------------------------------------- the README's cron line

CRON_PATHS = {
    "gprwarn": "/opt/gprwarn/venv/bin/gprwarn",
    "state": "/var/lib/gprwarn",
    "incoming": "/srv/gpr/incoming",
}


#: What cron gives a job: no venv on PATH, no PYTHONPATH, nothing of the login shell.
CRON_ENV = ("PATH=/usr/bin:/bin", "SHELL=/bin/sh", "LOGNAME=gprwarn")
STATUS_ARGS = ("--perfdata", "--max-age", "2d")


def _cron_line(document: Path, runs: str = " status ") -> str:
    """The first ``*/15`` line of the document's cron section whose command holds ``runs``."""
    text = document.read_text()
    section = text[text.index("unning it from cron") :]
    lines = [line for line in section.splitlines() if line.startswith("*/15 ") and runs in line]
    assert lines, f"{document.name}: no */15 cron line running {runs!r} in its cron section"
    return lines[0]


def _as_cron(command: str, home: Path) -> subprocess.CompletedProcess:
    """``command`` run by ``/bin/sh`` with cron's bare environment, from ``home``."""
    return subprocess.run(
        ["/usr/bin/env", "-i", *CRON_ENV, f"HOME={home}", "/bin/sh", "-c", command],
        capture_output=True,
        text=True,
        timeout=180,
        cwd=home,
    )


def test_the_readme_cron_line_works_under_cron_s_environment(tmp_path):
    line = _cron_line(ROOT / "README.md")
    assert _cron_line(ROOT / "docs" / "MONITORING.md") == line  # the copy agrees
    command = re.split(r"\s+", line, maxsplit=5)[5]
    assert "%" not in command  # cron turns an unescaped % into a newline
    for original in CRON_PATHS.values():
        assert original in command
    # A venv's gprwarn: an absolute path, the interpreter and the code under test.
    exe = tmp_path / "venv" / "bin" / "gprwarn"
    exe.parent.mkdir(parents=True)
    exe.write_text(f'#!/bin/sh\nPYTHONPATH={ROOT} exec {sys.executable} -m gprwarn "$@"\n')
    exe.chmod(0o755)
    state = tmp_path / "var" / "lib" / "gprwarn"  # missing: the line creates it
    incoming = tmp_path / "incoming"
    write_survey(site_survey(site_id="cron", convergence=[0.0] * 3), incoming / "a.nc")
    home = tmp_path / "home"
    home.mkdir()
    for original, mine in zip(CRON_PATHS.values(), (exe, state, incoming), strict=True):
        command = command.replace(original, str(mine))
    # No redirection straight into the file a monitoring system reads.
    assert not re.search(r">\s*\S*status\.(txt|rc)\b", command)

    first = _as_cron(command, home)
    assert first.returncode == 0, first.stderr  # as docs/MONITORING.md says
    assert "1 file: 1 stored (3 new epochs)" in first.stdout  # mailed: something happened
    direct = subprocess.run(
        [str(exe), "status", "--db", str(state / "gprwarn.sqlite"), *STATUS_ARGS],
        capture_output=True,
        text=True,
        timeout=60,
    )
    text = (state / "status.txt").read_text()
    assert text == direct.stdout and text.endswith("\n") and text.startswith(LEVELS)
    assert (state / "status.rc").read_text() == f"{direct.returncode}\n"
    assert sorted(p.name for p in state.iterdir() if not p.name.startswith("gprwarn.sqlite")) == [
        "status.rc",
        "status.txt",
    ]  # no temporary file left behind
    again = _as_cron(command, home)  # nothing new: no output, so cron sends no mail
    assert (again.returncode, again.stdout, again.stderr) == (0, "", "")
    assert (state / "status.txt").read_text() == text


#: node_exporter's textfile directory in the README's Prometheus line (Debian's default).
TEXTFILE_DIR = "/var/lib/prometheus/node-exporter"


def test_the_readme_textfile_cron_line_works_under_cron_s_environment(tmp_path):
    from prometheus_client.parser import text_string_to_metric_families

    line = _cron_line(ROOT / "README.md", " export-metrics ")
    assert _cron_line(ROOT / "docs" / "MONITORING.md", " export-metrics ") == line
    command = re.split(r"\s+", line, maxsplit=5)[5]
    assert "%" not in command and not re.search(r">\s*\S*\.prom\b", command)
    exe = tmp_path / "venv" / "bin" / "gprwarn"
    exe.parent.mkdir(parents=True)
    exe.write_text(f'#!/bin/sh\nPYTHONPATH={ROOT} exec {sys.executable} -m gprwarn "$@"\n')
    exe.chmod(0o755)
    state, incoming = tmp_path / "var" / "lib" / "gprwarn", tmp_path / "incoming"
    textfile = tmp_path / "node-exporter"  # node_exporter's package creates it
    textfile.mkdir()
    write_survey(site_survey(site_id="cron", convergence=[0.0] * 3), incoming / "a.nc")
    paths = {**CRON_PATHS, "textfile": TEXTFILE_DIR}
    for original, mine in zip(paths.values(), (exe, state, incoming, textfile), strict=True):
        assert original in command
        command = command.replace(original, str(mine))
    home = tmp_path / "home"
    home.mkdir()

    first = _as_cron(command, home)
    assert first.returncode == 0, first.stderr
    assert "1 file: 1 stored (3 new epochs)" in first.stdout
    assert [p.name for p in textfile.iterdir()] == ["gprwarn.prom"]  # no temporary file
    text = (textfile / "gprwarn.prom").read_text()
    status = subprocess.run(
        [str(exe), "status", "--db", str(state / "gprwarn.sqlite"), "--json", "--max-age", "2d"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    (row,) = json.loads(status.stdout)
    families = {f.name: f for f in text_string_to_metric_families(text)}
    (level,) = families["gprwarn_level"].samples
    assert level.labels == {"site": "cron"}
    assert level.value == ("OK", "WARNING", "CRITICAL", "UNKNOWN").index(row["level"])
    again = _as_cron(command, home)  # nothing new: no output, so cron sends no mail
    assert (again.returncode, again.stdout, again.stderr) == (0, "", "")


def test_a_file_named_explicitly_is_taken_whatever_its_name(tmp_path):
    named = tmp_path / ".hidden.NC4"
    shutil.copy(
        write_survey(site_survey(site_id="h", convergence=[0.0]), tmp_path / "h.nc"), named
    )
    result = _run("ingest", "--db", str(tmp_path / "db.sqlite"), str(named))
    assert result.exit_code == 0 and result.stdout.startswith(f"stored {named}: site h")
