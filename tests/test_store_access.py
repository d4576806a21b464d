"""Stores that cannot be opened: read-only directories, missing paths, broken files.

Read commands open the store read-only and still read it where they cannot
write; a mistyped path is "no such store" or "no such directory", never an
empty store or a new tree; every failure is one line, never a traceback.
"""

from __future__ import annotations

import ctypes
import json
import os
import sqlite3
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from click.testing import CliRunner
from monitor_sites import site_survey

from gprwarn.cli import main
from gprwarn.exceptions import StoreError
from gprwarn.site.status import STATUS_KEYS
from gprwarn.store import default_db_path, open_store
from gprwarn.survey import write_survey

#: Linux capabilities that let root ignore a directory's permissions.
_CAP_DAC_OVERRIDE, _CAP_DAC_READ_SEARCH = 1, 2
_PR_CAPBSET_DROP = 24


def _run(*args: str) -> object:
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def _without_dac_override() -> None:
    """preexec_fn: the child (root or not) obeys file permissions like any user.

    Root ignores a directory's write permission; dropping these capabilities
    from the bounding set before exec makes the new program, root included,
    lose them. Stdlib only (ctypes), no setpriv or capsh needed.
    """
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (_CAP_DAC_OVERRIDE, _CAP_DAC_READ_SEARCH):
        if libc.prctl(_PR_CAPBSET_DROP, cap, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP)")


@pytest.fixture
def as_unprivileged(tmp_path) -> Callable[..., subprocess.CompletedProcess[str]]:
    """Run ``python -m gprwarn ARGS`` as a process that obeys directory permissions."""
    preexec = None
    if os.geteuid() == 0:
        preexec = _without_dac_override
        probe_dir = tmp_path / "probe"
        probe_dir.mkdir()
        probe_dir.chmod(0o555)
        try:
            probe = subprocess.run(
                [sys.executable, "-c", f"open({str(probe_dir / 'x')!r}, 'w')"],
                preexec_fn=preexec,
                capture_output=True,
                timeout=60,
            )
        except (OSError, subprocess.SubprocessError) as exc:
            pytest.skip(f"cannot drop root's permission override here: {exc}")
        finally:
            probe_dir.chmod(0o755)
        if probe.returncode == 0:
            pytest.skip("root's permission override cannot be dropped here")

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "gprwarn", *args],
            preexec_fn=preexec,
            capture_output=True,
            text=True,
            timeout=120,
        )

    return run


@pytest.fixture
def read_only_store(tmp_path) -> Iterator[Path]:
    """A store of one quiet site in a directory nobody may write (the writer has closed)."""
    survey = write_survey(site_survey(convergence=[0.0] * 3), tmp_path / "quiet.nc")
    folder = tmp_path / "ro"
    folder.mkdir()
    db = folder / "s.sqlite"
    result = _run("ingest", "--db", str(db), "--model", "none", str(survey))
    assert result.exit_code == 0, result.output
    # The last connection closed: SQLite removed the -wal and -shm files.
    assert sorted(p.name for p in folder.iterdir()) == ["s.sqlite", "s.sqlite.lock"]
    folder.chmod(0o555)
    try:
        yield db
    finally:
        folder.chmod(0o755)


def test_read_commands_read_a_store_in_a_read_only_directory(
    read_only_store, as_unprivileged, tmp_path
):
    db = str(read_only_store)
    status = as_unprivileged("status", "--db", db)
    assert status.returncode == 0, status.stdout + status.stderr
    assert status.stdout.startswith("OK site-a: epoch 2026-01-03T00:00:00Z")
    history = as_unprivileged("history", "--db", db, "site-a", "--json")
    assert history.returncode == 0, history.stderr
    assert [row["event"] for row in json.loads(history.stdout)] == [0, 1, 2]
    out = tmp_path / "report"
    report = as_unprivileged("report", "--db", db, "site-a", "-o", str(out))
    assert report.returncode == 0, report.stderr
    assert (out / "index.html").is_file()
    # Nothing was written next to the store (it could not be, and was not tried).
    assert sorted(p.name for p in read_only_store.parent.iterdir()) == [
        "s.sqlite",
        "s.sqlite.lock",
    ]


def test_a_reader_in_a_read_only_directory_sees_a_live_writers_commits(
    read_only_store, as_unprivileged
):
    """While a writer holds the store open (its -wal and -shm exist), the reader reads
    through them: it must see the writer's latest commit, as immutable mode would not."""
    folder = read_only_store.parent
    folder.chmod(0o755)
    writer = sqlite3.connect(read_only_store, isolation_level=None)
    writer.execute("PRAGMA journal_mode = WAL")
    writer.execute("UPDATE epochs SET level = 2, findings = '[]' WHERE event = 2")
    for name in ("s.sqlite-wal", "s.sqlite-shm"):
        (folder / name).chmod(0o644)
    folder.chmod(0o555)
    try:
        status = as_unprivileged("status", "--db", str(read_only_store))
        assert status.returncode == 2 and status.stdout.startswith("CRITICAL site-a:"), (
            status.stdout + status.stderr
        )
    finally:
        folder.chmod(0o755)
        writer.close()


def test_ingest_into_a_read_only_directory_is_one_line(read_only_store, as_unprivileged, tmp_path):
    survey = write_survey(site_survey(site_id="other", convergence=[0.0] * 2), tmp_path / "o.nc")
    result = as_unprivileged("ingest", "--db", str(read_only_store), str(survey))
    assert result.returncode == 3  # ingest's code for a store it cannot use (README)
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"gprwarn ingest: {read_only_store}: ")


def test_an_explicit_store_in_a_missing_directory_is_refused(tmp_path, monkeypatch):
    survey = write_survey(site_survey(convergence=[0.0] * 2), tmp_path / "a.nc")
    typo = tmp_path / "no" / "such" / "s.sqlite"
    result = _run("ingest", "--db", str(typo), str(survey))
    assert result.exit_code == 3  # ingest's code for a store it cannot use (README)
    assert result.stderr.strip() == (
        f"gprwarn ingest: {typo}: no such directory: {typo.parent} "
        "(only the default store's directory is created; create it first)"
    )
    assert not (tmp_path / "no").exists()
    # The same through $GPRWARN_DB, in the library.
    monkeypatch.setenv("GPRWARN_DB", str(typo))
    with pytest.raises(StoreError, match="no such directory"):
        open_store()
    assert not (tmp_path / "no").exists()


def test_the_default_store_location_is_created(tmp_path, monkeypatch):
    monkeypatch.delenv("GPRWARN_DB", raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    with open_store() as store:
        assert store.site_ids() == []
    assert default_db_path() == tmp_path / "xdg" / "gprwarn" / "gprwarn.sqlite"
    assert default_db_path().is_file()


@pytest.mark.parametrize("command", ["status", "history", "report", "forget"])
def test_a_missing_store_is_no_such_store(tmp_path, command):
    typo = tmp_path / "typo.sqlite"
    args = {
        "status": [],
        "history": ["site-a"],
        "report": ["site-a", "-o", str(tmp_path / "out")],
        "forget": ["site-a", "--yes"],
    }[command]
    result = _run(command, "--db", str(typo), *args)
    if command == "status":
        expected = f"UNKNOWN: gprwarn status: no such store: {typo}\n"
        assert (result.exit_code, result.stdout) == (3, expected)
    else:
        assert result.exit_code == 1
        assert result.stderr == f"gprwarn {command}: no such store: {typo}\n"
    assert not typo.exists() and not (tmp_path / "out").exists()


def test_status_json_of_a_missing_store(tmp_path):
    typo = tmp_path / "typo.sqlite"
    result = _run("status", "--db", str(typo), "--json")
    assert result.exit_code == 3
    (row,) = json.loads(result.stdout)
    # every status key, null where unknown (gprwarn.site.status.STATUS_KEYS)
    assert list(row) == list(STATUS_KEYS)
    assert (row["site_id"], row["level"]) == (None, "UNKNOWN")
    assert row["reason"] == f"gprwarn status: no such store: {typo}"


def test_an_existing_empty_store_still_holds_no_site_yet(tmp_path):
    db = tmp_path / "empty.sqlite"
    open_store(db).close()
    result = _run("status", "--db", str(db))
    assert (result.exit_code, result.stdout) == (3, f"UNKNOWN: the store {db} holds no site yet\n")


@pytest.mark.parametrize("command", ["status", "history", "report", "forget", "ingest"])
def test_a_file_that_is_not_a_store_is_one_line_naming_it(tmp_path, command):
    bogus = tmp_path / "notes.sqlite"
    bogus.write_text("not a database, just notes\n" * 200)
    survey = write_survey(site_survey(convergence=[0.0] * 2), tmp_path / "a.nc")
    args = {
        "status": [],
        "history": ["site-a"],
        "report": ["site-a", "-o", str(tmp_path / "out")],
        "forget": ["site-a", "--yes"],
        "ingest": [str(survey)],
    }[command]
    result = _run(command, "--db", str(bogus), *args)
    text = result.stdout if command == "status" else result.stderr
    prefix = "UNKNOWN: gprwarn status: " if command == "status" else f"gprwarn {command}: "
    # status: UNKNOWN; ingest: its store-error code (README); the others: 1
    assert result.exit_code == (3 if command in ("status", "ingest") else 1)
    assert text == f"{prefix}{bogus}: not a usable gprwarn store: file is not a database\n"
    assert bogus.read_text() == "not a database, just notes\n" * 200


def test_a_read_only_store_refuses_writes_and_creates_nothing(tmp_path):
    db = tmp_path / "s.sqlite"
    with pytest.raises(StoreError, match=f"no such store: {db}"):
        open_store(db, read_only=True)
    assert list(tmp_path.iterdir()) == []
    open_store(db).close()
    with open_store(db, read_only=True) as store:
        with pytest.raises(StoreError, match="opened read-only"), store.transaction():
            pass
        assert store.site_ids() == []


def test_a_reader_where_it_may_write_leaves_no_wal_files_behind(tmp_path):
    """Left behind, owned by the monitoring user, they would stand in the way of
    another user's ingest; a reader that can write closes the store as a writer does."""
    survey = write_survey(site_survey(convergence=[0.0] * 2), tmp_path / "a.nc")
    folder = tmp_path / "store"
    folder.mkdir()
    db = folder / "s.sqlite"
    assert _run("ingest", "--db", str(db), "--model", "none", str(survey)).exit_code == 0
    assert _run("status", "--db", str(db)).exit_code == 0
    assert sorted(p.name for p in folder.iterdir()) == ["s.sqlite", "s.sqlite.lock"]
