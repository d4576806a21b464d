"""Ingest and the commands on both store backends: the same guarantees on SQLite and PostgreSQL.

Every test here runs once per backend (``store_url`` / ``new_store_url``,
tests/conftest.py), the PostgreSQL one against a real server; the concurrency
tests at the end are PostgreSQL's own (writers of different sites in
parallel). What the stores hold is compared through the store interface
(:func:`_contents`), not the backends' own tables.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import urllib.parse
from pathlib import Path

import pytest
from click.testing import CliRunner
from monitor_sites import site_survey
from test_ingest import CLOSING, FAST, _levels, _split

from gprwarn.cli import main
from gprwarn.site import ingest as ingest_module
from gprwarn.site.ingest import REJECTED, STORED, UNCHANGED, ingest_file
from gprwarn.store import Store, open_store
from gprwarn.store.postgres import NEEDS_DRIVER
from gprwarn.survey import write_survey


def _run(*args: str):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def _gprwarn(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "gprwarn", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _contents(store: Store) -> list[tuple]:
    """Everything a store holds of its sites and epochs, but the ingest times."""

    def js(value: object) -> str:
        return json.dumps(value, sort_keys=True)  # NaN reads as NaN: equal as text

    out: list[tuple] = []
    for site in store.iter_sites():
        out.append(
            (site.site_id, site.reference_ns, site.region_ids.tobytes(), js(site.reference))
        )
        out.append((js(site.settings),))
        for e in store.epochs(site.site_id):
            out.append(
                (
                    e.site_id,
                    e.time_ns,
                    e.digest,
                    e.source,
                    e.file_hash,
                    e.event,
                    e.sigma,
                    e.region_positions.shape,
                    e.region_positions.tobytes(),
                    e.n_missing,
                    tuple(d.tobytes() for d in e.diagrams),
                    js(e.features),
                    js(e.truth),
                    e.level,
                    js(e.findings),
                    js(e.movement),
                )
            )
    return out


@pytest.fixture
def closing_file(tmp_path):
    return write_survey(site_survey(convergence=CLOSING), tmp_path / "closing.nc")


def test_one_file_is_stored_in_one_transaction_or_not_at_all(store_url, closing_file, monkeypatch):
    def fail(*args: object, **kw: object) -> None:
        raise RuntimeError("the levels could not be computed")

    # A failure after the epochs were written, before the file was recorded.
    with monkeypatch.context() as patch:
        patch.setattr(ingest_module, "reevaluate", fail)
        with open_store(store_url) as store, pytest.raises(RuntimeError, match="levels"):
            ingest_file(store, closing_file, settings=FAST)
    with open_store(store_url) as store:
        assert store.site_ids() == [] and store.summaries("site-a") == []
        result = ingest_file(store, closing_file, settings=FAST)
        assert (result.status, result.stored) == (STORED, len(CLOSING))
        assert len(store.epochs("site-a")) == len(CLOSING)


def test_the_same_file_again_is_unchanged_and_the_same_epochs_are_skipped(
    store_url, closing_file, tmp_path
):
    with open_store(store_url) as store:
        ingest_file(store, closing_file, settings=FAST)
        before = _contents(store)
    with open_store(store_url) as store:
        assert ingest_file(store, closing_file, settings=FAST).status == UNCHANGED
        copy = write_survey(site_survey(convergence=CLOSING), tmp_path / "copy.nc", classic=True)
        other = ingest_file(store, copy, settings=FAST)
        assert (other.status, other.stored, other.skipped) == (STORED, 0, len(CLOSING))
        assert _contents(store) == before


def test_out_of_order_files_give_the_in_order_levels(new_store_url, tmp_path):
    survey = site_survey(convergence=CLOSING)
    whole = write_survey(survey, tmp_path / "whole.nc")
    parts = _split(survey, [slice(0, 4), slice(8, 12), slice(4, 8)])
    files = [write_survey(p, tmp_path / f"part{i}.nc") for i, p in enumerate(parts)]
    with open_store(new_store_url()) as a, open_store(new_store_url()) as b:
        ingest_file(a, whole, settings=FAST)
        for f in files:
            assert ingest_file(b, f, settings=FAST).status == STORED
        assert [s.time_ns for s in b.summaries("site-a")] == [
            s.time_ns for s in a.summaries("site-a")
        ]
        assert _levels(a) == _levels(b)
        assert [s.findings for s in a.summaries("site-a")] == [
            s.findings for s in b.summaries("site-a")
        ]


def test_a_conflicting_epoch_is_refused_unless_replace(store_url, closing_file, tmp_path):
    with open_store(store_url) as store:
        ingest_file(store, closing_file, settings=FAST)
        before = _contents(store)
        changed = site_survey(convergence=CLOSING, seed=99)  # same epochs, other noise
        path = write_survey(changed, tmp_path / "changed.nc")
        refused = ingest_file(store, path, settings=FAST)
        assert refused.status == REJECTED and "--replace" in refused.message
        assert _contents(store) == before
        replaced = ingest_file(store, path, replace=True, settings=FAST)
        assert (replaced.status, replaced.replaced) == (STORED, len(CLOSING))
        assert [e.digest for e in store.epochs("site-a")] == [
            changed.epoch_digest(i) for i in range(len(CLOSING))
        ]
        # The old file no longer describes the store, so it is not skipped as unchanged.
        assert ingest_file(store, closing_file, settings=FAST).status == REJECTED


@pytest.fixture
def three_sites(tmp_path):
    """Quiet (OK), one step of closing (WARNING), closing on (CRITICAL), rules alone."""
    root = tmp_path / "sites"
    root.mkdir()
    write_survey(site_survey(site_id="quiet", convergence=[0.0] * 6), root / "q.nc")
    write_survey(site_survey(site_id="warn", convergence=(0, 0, 0.3)), root / "w.nc")
    write_survey(site_survey(site_id="crit", convergence=CLOSING), root / "c.nc")
    return root


def test_ingest_status_history_and_forget_through_the_command_line(store_url, three_sites):
    ingested = _run("ingest", "--db", store_url, "--model", "none", str(three_sites))
    assert ingested.exit_code == 0, ingested.output
    for args, code in [(["quiet"], 0), (["warn"], 1), (["crit"], 2), ([], 2), (["nowhere"], 3)]:
        result = _run("status", "--db", store_url, *args)
        assert result.exit_code == code, (args, result.output)
    lines = _run("status", "--db", store_url).stdout.splitlines()
    assert [line.split()[:2] for line in lines] == [
        ["CRITICAL", "crit:"],
        ["WARNING", "warn:"],
        ["OK", "quiet:"],
    ]
    history = json.loads(_run("history", "--db", store_url, "crit", "--json").stdout)
    with open_store(store_url, read_only=True) as store:
        levels = [s.level for s in store.summaries("crit")]
    assert len(history) == len(CLOSING)
    assert [r["level"] for r in history] == [
        ["OK", "WARNING", "CRITICAL", "UNKNOWN"][x] for x in levels
    ]
    forgot = _run("forget", "--db", store_url, "--yes", "warn", "quiet")
    assert forgot.exit_code == 0 and "forgot site warn: 3 epochs removed" in forgot.stdout
    with open_store(store_url, read_only=True) as store:
        assert store.site_ids() == ["crit"]
    # Their files are no longer known: ingesting again stores them again.
    again = _run("ingest", "--db", store_url, "--model", "none", str(three_sites))
    assert again.exit_code == 0 and "2 stored (9 new epochs)" in again.output, again.output


def test_both_backends_hold_the_same_after_the_same_ingest(tmp_path, postgres_url, three_sites):
    lite = str(tmp_path / "s.sqlite")
    for db in (lite, postgres_url):
        assert _run("ingest", "--db", db, "--model", "none", str(three_sites)).exit_code == 0
    with open_store(lite) as a, open_store(postgres_url) as b:
        assert _contents(a) == _contents(b) != []
    # Status as the commands show it (its age, read off the clock, aside).
    a, b = (json.loads(_run("status", "--db", db, "--json").stdout) for db in (lite, postgres_url))
    assert [(r["site_id"], r["level"], r["reason"]) for r in a] == [
        (r["site_id"], r["level"], r["reason"]) for r in b
    ]


_WITHOUT_PSYCOPG = (
    "import sys; sys.modules['psycopg'] = None; from gprwarn.cli import main; main()"
)


def test_a_server_url_without_psycopg_is_one_line_exit_2_or_unknown(tmp_path, closing_file):
    url = "postgresql://nobody@127.0.0.1:1/none"

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-c", _WITHOUT_PSYCOPG, *args], capture_output=True, text=True
        )

    ingest = run("ingest", "--db", url, str(closing_file))
    assert ingest.returncode == 2, ingest.stderr
    assert ingest.stderr.splitlines()[0] == f"gprwarn ingest: {NEEDS_DRIVER}"
    assert "Traceback" not in ingest.stderr
    status = run("status", "--db", url)
    assert status.returncode == 3
    assert status.stdout.strip() == f"UNKNOWN: gprwarn status: {NEEDS_DRIVER}"
    unknown = run("ingest", "--db", "mysql://u@h/d", str(closing_file))
    assert unknown.returncode == 2 and "unknown store URL scheme 'mysql'" in unknown.stderr


# ---------------------------------------------------------------- PostgreSQL, concurrent


def test_two_processes_on_one_site_serialise_without_duplicate_or_error(postgres_url, tmp_path):
    shared = write_survey(site_survey(site_id="shared", convergence=CLOSING), tmp_path / "s.nc")
    copies = [shutil.copy(shared, tmp_path / f"copy{i}.nc") for i in range(2)]
    halves = _split(site_survey(site_id="shared", convergence=CLOSING), [slice(0, 12, 2)])
    half = write_survey(halves[0], tmp_path / "half.nc", classic=True)  # other bytes
    procs = [
        _gprwarn("ingest", "--db", postgres_url, "--model", "none", str(copies[0]), str(half)),
        _gprwarn("ingest", "--db", postgres_url, "--model", "none", str(half), str(copies[1])),
    ]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err
    with open_store(postgres_url, read_only=True) as store:
        assert store.site_ids() == ["shared"]
        times = [s.time_ns for s in store.summaries("shared")]
        assert len(times) == len(set(times)) == len(CLOSING)
        # Each epoch stored once, from one of the files, whichever came first.
        assert {e.digest for e in store.epochs("shared")} == {
            site_survey(site_id="shared", convergence=CLOSING).epoch_digest(i)
            for i in range(len(CLOSING))
        }


def _sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def test_status_and_history_load_no_numpy_on_either_backend(store_url, three_sites, tmp_path):
    # status runs from cron on every check: numpy's import is most of its start-up.
    assert _run("ingest", "--db", store_url, "--model", "none", str(three_sites)).exit_code == 0
    mods = str(tmp_path / "mods.json")
    for command in (["status"], ["history", "crit", "--json"]):
        probe = (
            "import json, sys\n"
            "from gprwarn.cli import main\n"
            "try:\n"
            f"    main({[*command, '--db', store_url]!r})\n"
            "except SystemExit as exc:\n"
            "    code = exc.code\n"
            f"open({mods!r}, 'w').write(json.dumps([code, sorted(sys.modules)]))\n"
        )
        subprocess.run([sys.executable, "-c", probe], capture_output=True, check=True)
        code, loaded = json.loads(Path(mods).read_text())
        assert code in (0, 2), command  # it worked: CRITICAL is the worst site's level
        assert "numpy" not in loaded, command


def test_eight_processes_over_four_sites_store_every_epoch_once(postgres_url, tmp_path):
    # Two files a site, overlapping (both start at the site's event 0, so either may
    # found it), and all eight processes started at once: two writers of each site
    # race for its lock while the other sites' writers run beside them.
    surveys = {
        f"q{i}": site_survey(site_id=f"q{i}", convergence=CLOSING[:8], seed=i) for i in range(4)
    }
    files = []
    for site_id, survey in surveys.items():
        for name, part in (("a", slice(0, 5)), ("b", [0, 3, 4, 5, 6, 7])):
            (piece,) = _split(survey, [part])
            files.append(write_survey(piece, tmp_path / f"{site_id}{name}.nc"))
    procs = [_gprwarn("ingest", "--db", postgres_url, "--model", "none", str(f)) for f in files]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err
    with open_store(postgres_url, read_only=True) as store:
        assert store.site_ids() == sorted(surveys)
        for site_id, survey in surveys.items():
            epochs = store.epochs(site_id)
            times = [e.time_ns for e in epochs]
            assert times == sorted(set(times)) and len(times) == 8, site_id
            assert [e.digest for e in epochs] == [survey.epoch_digest(i) for i in range(8)]
        assert all(store.file_known(_sha256(f)) for f in files)


# ---------------------------------------------------------------- PostgreSQL, failures


def _schema_connection(url: str):
    """A connection of the test's own to the store's database and schema (manual commits)."""
    import psycopg

    return psycopg.connect(url)


def _hold_file_row(conn, path: Path) -> None:
    """Insert, uncommitted, the ``files`` row an ingest of ``path`` writes last.

    The ingest's own insert of that row then waits for this transaction, with
    its site and epochs already written: a writer held mid-transaction for as
    long as the test likes, without a sleep or a hook in the code.
    """
    conn.execute(
        "INSERT INTO files VALUES (%s, 'held by the test', 'nobody', 0, 0)", (_sha256(path),)
    )


def _waiting_backend(conn_url: str, proc: subprocess.Popen, timeout: float = 120) -> int:
    """The server pid of the session waiting for a lock on ``files``; fails if ``proc`` ends."""
    import psycopg

    deadline = time.monotonic() + timeout
    with psycopg.connect(conn_url, autocommit=True) as watcher:
        while True:
            row = watcher.execute(
                "SELECT pid FROM pg_stat_activity WHERE datname = current_database() "
                "AND wait_event_type = 'Lock' AND query LIKE 'INSERT INTO files%%'"
            ).fetchone()
            if row is not None:
                return int(row[0])
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the ingest never reached its files row"
            time.sleep(0.05)


def _backend_gone(conn_url: str, pid: int, timeout: float = 60) -> None:
    import psycopg

    deadline = time.monotonic() + timeout
    with psycopg.connect(conn_url, autocommit=True) as watcher:
        while watcher.execute(
            "SELECT count(*) FROM pg_stat_activity WHERE pid = %s", (pid,)
        ).fetchone() != (0,):
            assert time.monotonic() < deadline, f"server process {pid} still there"
            time.sleep(0.05)


def test_a_writer_killed_mid_transaction_leaves_nothing_of_its_file(postgres_url, closing_file):
    import psycopg

    with _schema_connection(postgres_url) as held:
        open_store(postgres_url).close()  # the schema, so the test can hold a row in it
        _hold_file_row(held, closing_file)
        proc = _gprwarn("ingest", "--db", postgres_url, "--model", "none", str(closing_file))
        try:
            pid = _waiting_backend(postgres_url, proc)
            with psycopg.connect(postgres_url, autocommit=True) as watcher:
                # Mid-transaction indeed: the waiting session has written epochs.
                wrote = watcher.execute(
                    "SELECT count(*) FROM pg_locks WHERE pid = %s "
                    "AND relation = 'epochs'::regclass AND mode = 'RowExclusiveLock'",
                    (pid,),
                ).fetchone()
            assert wrote == (1,)
            os.kill(proc.pid, signal.SIGKILL)
            assert proc.wait(timeout=30) == -signal.SIGKILL
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.communicate()
        held.rollback()  # the killed writer's insert goes on, then finds its client gone
    _backend_gone(postgres_url, pid)
    with open_store(postgres_url, read_only=True) as store:
        assert store.site_ids() == [] and store.summaries("site-a") == []
        assert not store.file_known(_sha256(closing_file))
    again = _run("ingest", "--db", postgres_url, "--model", "none", str(closing_file))
    assert again.exit_code == 0, again.output
    with open_store(postgres_url, read_only=True) as store:
        assert len(store.epochs("site-a")) == len(CLOSING)


def _with_password(url: str, password: str) -> str:
    parts = urllib.parse.urlsplit(url)
    user, _, host = parts.netloc.rpartition("@")
    return urllib.parse.urlunsplit(
        (parts.scheme, f"{user}:{password}@{host}", parts.path, parts.query, "")
    )


def test_the_server_lost_mid_batch_is_one_line_naming_the_store_and_the_rerun_completes(
    postgres_url, tmp_path
):
    import psycopg

    files = [
        write_survey(site_survey(site_id=f"m{i}", convergence=CLOSING[:4]), tmp_path / f"{i}.nc")
        for i in range(3)
    ]
    # A password in the URL (trust authentication never asks for it): it must never show.
    url = _with_password(postgres_url, "s3cret")
    open_store(url).close()
    with _schema_connection(postgres_url) as held:
        _hold_file_row(held, files[1])
        proc = _gprwarn("ingest", "--db", url, "--model", "none", *map(str, files))
        try:
            pid = _waiting_backend(postgres_url, proc)
            with psycopg.connect(postgres_url, autocommit=True) as admin:
                # The server ends the ingest's session, as a restart or a failover would.
                assert admin.execute("SELECT pg_terminate_backend(%s)", (pid,)).fetchone() == (
                    True,
                )
            out, err = proc.communicate(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        held.rollback()
    assert proc.returncode == 3, (out, err)
    assert "s3cret" not in out + err and "Traceback" not in err
    (line,) = err.splitlines()
    name = postgres_url.replace("postgresql://", "")
    assert line.startswith(f"gprwarn ingest: postgresql://{name}: lost the connection"), line
    assert "1 stored" in out and "2 not ingested" in out, out
    with open_store(postgres_url, read_only=True) as store:
        assert store.site_ids() == ["m0"]
    again = _gprwarn("ingest", "--db", url, "--model", "none", *map(str, files))
    out, err = again.communicate(timeout=300)
    assert again.returncode == 0, err
    assert "2 stored" in out and "1 unchanged" in out, out
    with open_store(postgres_url, read_only=True) as store:
        assert store.site_ids() == ["m0", "m1", "m2"]
        assert all(len(store.summaries(s)) == 4 for s in store.site_ids())


class _PasswordRefuser:
    """A TCP server that speaks just enough of the PostgreSQL protocol to refuse a password.

    The test server trusts every local login, so a wrong password is tested
    against this: it declines SSL and GSS encryption, asks for a cleartext
    password, records it, and answers as PostgreSQL does to a wrong one
    (FATAL, SQLSTATE 28P01).
    """

    def __init__(self) -> None:
        self.passwords: list[bytes] = []
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.server.accept()
            except OSError:
                return
            with conn:
                try:
                    while True:
                        (length,) = struct.unpack("!i", self._read(conn, 4))
                        body = self._read(conn, length - 4)
                        code = struct.unpack("!i", body[:4])[0]
                        if code in (80877103, 80877104):  # SSLRequest, GSSENCRequest
                            conn.sendall(b"N")
                            continue
                        break  # the startup message
                    conn.sendall(b"R" + struct.pack("!ii", 8, 3))  # cleartext password
                    assert self._read(conn, 1) == b"p"
                    (length,) = struct.unpack("!i", self._read(conn, 4))
                    self.passwords.append(self._read(conn, length - 4).rstrip(b"\0"))
                    fields = b"SFATAL\0VFATAL\0C28P01\0Mpassword authentication failed\0\0"
                    conn.sendall(b"E" + struct.pack("!i", len(fields) + 4) + fields)
                except (OSError, AssertionError, struct.error):
                    pass

    @staticmethod
    def _read(conn, n: int) -> bytes:
        data = b""
        while len(data) < n:
            chunk = conn.recv(n - len(data))
            if not chunk:
                raise OSError("closed")
            data += chunk
        return data

    def close(self) -> None:
        self.server.close()


@pytest.fixture
def password_refuser():
    server = _PasswordRefuser()
    yield server
    server.close()


@pytest.mark.parametrize("what", ["host", "port", "database", "user", "password", "malformed"])
def test_a_store_that_cannot_be_reached_is_one_line_exit_2_or_unknown(
    what, postgres_database, password_refuser, closing_file
):
    server = postgres_database.rsplit("/", 1)[0]  # postgresql://postgres@127.0.0.1:5432
    url = {
        "host": "postgresql://postgres:s3cret@host.invalid:5432/postgres",
        "port": "postgresql://postgres:s3cret@127.0.0.1:1/postgres",
        "database": f"{_with_password(server + '/no_such_database', 's3cret')}",
        "user": f"{server.replace('postgres@', 'nobody:s3cret@')}/postgres",
        "password": f"postgresql://postgres:s3cret@127.0.0.1:{password_refuser.port}/postgres",
        "malformed": "postgresql://postgres:s3cret@127.0.0.1:notaport/postgres",
    }[what]
    ingest = _run("ingest", "--db", url, "--model", "none", str(closing_file))
    assert ingest.exit_code == 2, ingest.output
    (line,) = ingest.stderr.splitlines()
    assert line.startswith("gprwarn ingest: postgresql://postgres@") or line.startswith(
        "gprwarn ingest: postgresql://nobody@"
    ), line
    assert "cannot connect to the store" in line and "s3cret" not in ingest.output
    status = _run("status", "--db", url)
    assert status.exit_code == 3
    (line,) = status.stdout.splitlines()
    assert line.startswith("UNKNOWN: gprwarn status: postgresql://") and "s3cret" not in line
    history = _run("history", "--db", url, "site-a")
    assert history.exit_code == 1 and "s3cret" not in history.output
    assert len(history.stderr.splitlines()) == 1
    if what == "password":
        assert password_refuser.passwords == [b"s3cret"] * 3  # it was asked, and refused
