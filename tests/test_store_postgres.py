"""The PostgreSQL store against a real server: schema, migrations, locks per site, URLs.

The contract both backends share is in test_store.py (``any_store``); these
are what only a server store has. The server is ``$GPRWARN_TEST_POSTGRES``
(default: the local one); without one these skip, or fail under ``CI=true``
(tests/conftest.py).
"""

from __future__ import annotations

import hashlib
import sqlite3
import subprocess
import sys
import threading

import psycopg
import pytest
from test_store import _epoch, _site

from gprwarn.exceptions import StoreConfigError
from gprwarn.store import StoreError, open_store, split_db, store_name
from gprwarn.store import postgres as pg
from gprwarn.store import sqlite as lite
from gprwarn.store.postgres import PostgresStore, lock_key, redact_url

#: How long a second writer may wait for a lock before the server says it could not
#: have it: only a fail-safe, so a test that would block for ever fails instead.
LOCK_TIMEOUT = "500ms"


def _waiting_store(url: str) -> PostgresStore:
    store = PostgresStore(url)
    store._conn.execute(f"SET lock_timeout = '{LOCK_TIMEOUT}'")
    return store


def _sqlite_columns(path) -> dict[str, list[str]]:
    with sqlite3.connect(path) as conn:
        tables = [
            r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")
        ]
        return {t: [r[1] for r in conn.execute(f"PRAGMA table_info({t})")] for t in tables}


def test_both_backends_have_the_same_tables_columns_and_version(postgres_url, tmp_path):
    lite.SQLiteStore(tmp_path / "s.sqlite").close()
    with PostgresStore(postgres_url) as store:
        assert store.schema_version() == lite.SCHEMA_VERSION == pg.SCHEMA_VERSION
        rows = store._conn.execute(
            "SELECT table_name, column_name FROM information_schema.columns "
            "WHERE table_schema = current_schema() ORDER BY table_name, ordinal_position"
        ).fetchall()
    columns: dict[str, list[str]] = {}
    for table, column in rows:
        columns.setdefault(table, []).append(column)
    assert columns == _sqlite_columns(tmp_path / "s.sqlite")


def test_an_older_store_is_migrated_and_a_newer_one_refused(postgres_url):
    # A store of schema version 1 (before the movement channel), written by hand.
    with psycopg.connect(postgres_url, autocommit=True) as conn:
        conn.execute("CREATE TABLE schema_version (version INTEGER NOT NULL)")
        conn.execute("INSERT INTO schema_version VALUES (1)")
        for statement in pg.MIGRATIONS[0].split(";"):
            if statement.strip():
                conn.execute(statement)
    with pytest.raises(StoreError, match=r"older.*run 'gprwarn ingest' once"):
        open_store(postgres_url, read_only=True)
    with open_store(postgres_url) as store:
        assert store.schema_version() == pg.SCHEMA_VERSION
        with store.transaction("s1"):
            store.put_site(_site())
            store.put_epochs([_epoch()])
        assert store.epochs("s1")[0].movement == {}
    with psycopg.connect(postgres_url, autocommit=True) as conn:
        conn.execute("UPDATE schema_version SET version = %s", (pg.SCHEMA_VERSION + 1,))
    for options in ({}, {"read_only": True}):
        with pytest.raises(StoreError, match="newer than this gprwarn understands"):
            open_store(postgres_url, **options)


def test_a_database_without_the_schema_is_no_store_to_read(postgres_url):
    with pytest.raises(StoreError, match="not a gprwarn store"):
        open_store(postgres_url, read_only=True)
    with pytest.raises(StoreError, match=r"^no such store: "):
        open_store(postgres_url, create=False)
    with psycopg.connect(postgres_url) as conn:
        assert conn.execute("SELECT to_regclass('schema_version')").fetchone() == (None,)


def test_a_read_only_store_refuses_writes(postgres_url):
    open_store(postgres_url).close()
    with open_store(postgres_url, read_only=True) as store:
        with pytest.raises(StoreError, match="read-only"), store.transaction("s1"):
            pass
        # The session itself is read-only: the server refuses a write too.
        with pytest.raises(psycopg.errors.ReadOnlySqlTransaction):
            store._conn.execute("INSERT INTO schema_version VALUES (9)")


def test_writers_of_different_sites_do_not_wait_for_each_other(postgres_url):
    first, second = PostgresStore(postgres_url), _waiting_store(postgres_url)
    with first.transaction("a"):
        first.put_site(_site("a"))
        # Would raise LockNotAvailable had it to wait for the first writer.
        with second.transaction("b"):
            second.put_site(_site("b"))
        assert second.site_ids() == ["b"]  # committed while "a" is still open
    assert first.site_ids() == ["a", "b"]
    first.close()
    second.close()


def test_two_writers_of_one_site_serialise(postgres_url):
    first, second = PostgresStore(postgres_url), _waiting_store(postgres_url)
    with first.transaction("a"):
        first.put_site(_site("a"))
        with pytest.raises(psycopg.errors.LockNotAvailable), second.transaction("a"):
            pass
        # A transaction over several sites waits for any of them.
        with pytest.raises(psycopg.errors.LockNotAvailable), second.transaction(["b", "a"]):
            pass
        # And one without a site (what migrations take) waits for every writer.
        with pytest.raises(psycopg.errors.LockNotAvailable), second.transaction():
            pass
    with second.transaction("a"):  # released at commit
        assert second.get_site("a") is not None
        second.put_epochs([_epoch("a")])
    assert [e.time_ns for e in first.epochs("a")] == [1_000]
    first.close()
    second.close()


def test_the_site_lock_key_is_the_same_in_every_process():
    # Python's hash() of a str differs between processes; the key must not.
    code = "from gprwarn.store.postgres import lock_key; print(lock_key('site:tunnel-7'))"
    keys = {
        subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True
        ).stdout.strip()
        for _ in range(2)
    }
    expected = int.from_bytes(
        hashlib.sha256(b"gprwarn:site:tunnel-7").digest()[:8], "little", signed=True
    )
    assert keys == {str(expected)} and lock_key("site:tunnel-7") == expected
    assert -(2**63) <= expected < 2**63


def test_urls_name_their_backend_and_messages_never_hold_a_password(tmp_path):
    assert split_db("postgres://u@h:5/d") == ("postgresql", "postgres://u@h:5/d")
    assert split_db("postgresql://u@h/d") == ("postgresql", "postgresql://u@h/d")
    assert split_db(f"sqlite://{tmp_path}/s.sqlite") == ("sqlite", f"{tmp_path}/s.sqlite")
    assert split_db("relative/dir/s.sqlite") == ("sqlite", "relative/dir/s.sqlite")
    with pytest.raises(StoreConfigError, match="unknown store URL scheme 'mysql'"):
        split_db("mysql://u@h/d")
    with pytest.raises(StoreConfigError, match="no host"):
        split_db("sqlite://host/s.sqlite")
    secret = "postgresql://alice:s3cret@127.0.0.1:1/db?password=s3cret&connect_timeout=2"
    assert redact_url(secret) == "postgresql://alice@127.0.0.1:1/db?connect_timeout=2"
    assert store_name(secret) == redact_url(secret)
    # Port 1: nothing listens there, so the connection fails; the message names the
    # store without the password.
    with pytest.raises(StoreError) as caught:
        open_store(secret)
    assert "s3cret" not in str(caught.value)
    assert str(caught.value).startswith("postgresql://alice@127.0.0.1:1/db")
    assert "\n" not in str(caught.value)


def test_an_sqlite_url_opens_the_same_file_as_its_path(tmp_path):
    path = tmp_path / "s.sqlite"
    with open_store(f"sqlite://{path}") as store, store.transaction():
        store.put_site(_site())
    with open_store(path, read_only=True) as store:
        assert store.site_ids() == ["s1"]


def test_a_process_that_waited_for_the_migration_sees_the_schema_made_meanwhile(postgres_url):
    # Two hosts creating one store at once: the second waits for the first's lock,
    # then must find the tables made, not try to create them again.
    result: dict[str, object] = {}
    with psycopg.connect(postgres_url) as first:  # a transaction open until the block ends
        first.execute("SELECT pg_advisory_xact_lock(%s)", (pg.GLOBAL_LOCK,))
        first.execute("CREATE TABLE schema_version (version INTEGER NOT NULL)")
        first.execute("INSERT INTO schema_version VALUES (%s)", (pg.SCHEMA_VERSION,))
        for step in pg.MIGRATIONS:
            for statement in step.split(";"):
                if statement.strip():
                    first.execute(statement)

        def second() -> None:
            try:
                PostgresStore(postgres_url).close()
                result["ok"] = True
            except Exception as exc:
                result["error"] = exc

        thread = threading.Thread(target=second)
        thread.start()
        # Until the second process waits on the lock (a condition, not a delay).
        with psycopg.connect(postgres_url, autocommit=True) as watcher:
            while watcher.execute(
                "SELECT count(*) FROM pg_locks l JOIN pg_database d ON d.oid = l.database "
                "WHERE locktype = 'advisory' AND NOT granted AND datname = current_database()"
            ).fetchone() == (0,):
                assert thread.is_alive(), result
        first.commit()
    thread.join()
    assert result == {"ok": True}
