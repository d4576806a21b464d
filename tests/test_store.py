"""The stores: schema and migrations, round trips, transactions, locking, location.

The contract tests (round trips, transactions, replace, summaries, latest,
delete) run on both backends through the ``any_store`` fixture
(tests/conftest.py); the PostgreSQL ones against a real server.
"""

from __future__ import annotations

import re
import sqlite3
import time
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gprwarn.store import (
    Assessment,
    EpochRecord,
    FileRecord,
    SiteRecord,
    StoreError,
    default_db_path,
    open_store,
    resolve_db_path,
)
from gprwarn.store.base import REFERENCE_ARRAYS
from gprwarn.store.sqlite import SCHEMA_VERSION, SQLiteStore


def _site(site_id: str = "s1") -> SiteRecord:
    return SiteRecord(
        site_id=site_id,
        reference_ns=1_000,
        region_ids=np.array([7, 3, 11], dtype=np.int64),
        reference={"time_ns": 1_000, "h1_longest_length": 21.8, "band": None},
        settings={"band_z": 4.0},
    )


def _epoch(site_id: str = "s1", t: int = 1_000, positions=None, **kw) -> EpochRecord:
    positions = (
        np.array([[0.0, 1.0], [np.nan, np.nan], [2.5, -1e6]]) if positions is None else positions
    )
    defaults = dict(
        site_id=site_id,
        time_ns=t,
        digest=f"d{t}",
        source="f.nc",
        file_hash="h",
        event=0,
        sigma=0.02,
        region_positions=positions,
        n_missing=1,
        diagrams=[np.array([[0.0, 1.5], [0.0, np.inf]]), np.array([[5.0, 26.8]])],
        features={"h1_longest_length": 21.8, "h1_count": 1.0, "h1_min_birth_long": np.nan},
        truth={"truth_crown_displacement": 0.2},
    )
    defaults.update(kw)
    return EpochRecord(**defaults)


@pytest.fixture
def store(any_store):
    """An empty store of each backend (``any_store``)."""
    return any_store


def _integrity_error(store) -> type[Exception]:
    """What each backend raises for a second epoch at the same instant without replace."""
    if isinstance(store, SQLiteStore):
        return sqlite3.IntegrityError
    import psycopg

    return psycopg.errors.UniqueViolation


def test_new_store_has_current_schema_and_wal(tmp_path):
    with SQLiteStore(tmp_path / "a" / "b.sqlite") as s:
        assert s.schema_version() == SCHEMA_VERSION
        assert s._conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    raw = sqlite3.connect(tmp_path / "a" / "b.sqlite")
    tables = {r[0] for r in raw.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    assert {"schema_version", "sites", "epochs", "files"} <= tables


def test_newer_schema_is_refused(tmp_path):
    path = tmp_path / "s.sqlite"
    SQLiteStore(path).close()
    raw = sqlite3.connect(path)
    raw.execute("UPDATE schema_version SET version = ?", (SCHEMA_VERSION + 1,))
    raw.commit()
    raw.close()
    with pytest.raises(StoreError, match="newer"):
        SQLiteStore(path)


def test_not_a_database_is_a_store_error(tmp_path):
    path = tmp_path / "junk.sqlite"
    path.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(StoreError, match=r"junk\.sqlite"):
        SQLiteStore(path)


def test_site_and_epoch_round_trip(store):
    site, epoch = _site(), _epoch()
    with store.transaction():
        store.put_site(site)
        store.put_epochs([epoch])
    got = store.get_site("s1")
    assert got.reference == site.reference and got.settings == site.settings
    np.testing.assert_array_equal(got.region_ids, site.region_ids)
    (back,) = store.epochs("s1")
    np.testing.assert_array_equal(back.region_positions, epoch.region_positions)
    for a, b in zip(back.diagrams, epoch.diagrams, strict=True):
        np.testing.assert_array_equal(a, b)  # inf deaths survive
    assert np.isnan(back.features["h1_min_birth_long"])
    assert back.truth == epoch.truth and back.event == 0 and back.sigma == 0.02
    assert store.site_ids() == ["s1"] and store.get_site("nope") is None
    assert store.get_reference("s1") == (site.reference, site.settings)
    assert store.get_reference("nope") is None


# The store is the test's own and emptied by every example, so one per test will do.
@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    arrays(
        np.float64,
        st.tuples(st.integers(1, 50), st.sampled_from([2, 3])),
        elements=st.floats(allow_nan=True, allow_infinity=False, width=64),
    )
)
def test_positions_round_trip_bit_exact(store, positions):
    with store.transaction():
        store.delete_site("s1")
        store.put_site(_site())
        store.put_epochs([_epoch(positions=positions)])
    (back,) = store.epochs("s1")
    assert back.region_positions.shape == positions.shape
    np.testing.assert_array_equal(back.region_positions, positions)


def test_failed_transaction_stores_nothing(store):
    with pytest.raises(RuntimeError), store.transaction():
        store.put_site(_site())
        store.put_epochs([_epoch()])
        raise RuntimeError("boom")
    assert store.site_ids() == [] and store.epochs("s1") == []


def test_writes_outside_a_transaction_are_refused(store):
    with pytest.raises(StoreError, match="transaction"):
        store.put_site(_site())


def test_duplicate_epoch_needs_replace(store):
    with store.transaction():
        store.put_site(_site())
        store.put_epochs([_epoch()])
        store.record_file("h", "f.nc", "s1", 1)
    with pytest.raises(_integrity_error(store)), store.transaction():
        store.put_epochs([_epoch(digest="other")])
    with store.transaction():
        store.put_epochs([_epoch(digest="other", file_hash="h2")], replace=True)
    assert store.epoch_digests("s1", [1_000, 2_000]) == {1_000: ("other", "f.nc")}
    # The replaced epoch's file no longer describes the store: no longer "known".
    assert not store.file_known("h")


def test_summaries_since_with_lookback_match_brute_force(store):
    times = [50, 10, 40, 20, 30, 60]
    with store.transaction():
        store.put_site(_site())
        store.put_epochs([_epoch(t=t, digest=str(t)) for t in times])
    every = [s.time_ns for s in store.summaries("s1")]
    assert every == sorted(times)
    for since in (0, 10, 25, 30, 61):
        for lookback in (0, 1, 2, 10):
            got = [s.time_ns for s in store.summaries("s1", since_ns=since, lookback=lookback)]
            before = [t for t in sorted(times) if t < since][-lookback:] if lookback else []
            assert got == before + [t for t in sorted(times) if t >= since]


def test_assessments_and_latest(store):
    with store.transaction():
        for name in ("b", "a"):
            store.put_site(_site(name))
            store.put_epochs([_epoch(name, t) for t in (5, 9, 7)])
        store.set_assessments("a", [Assessment(9, 2, [{"rule": "r", "reason": "why"}])])
    latest = store.latest()
    assert [(s.site_id, s.time_ns) for s in latest] == [("a", 9), ("b", 9)]
    assert latest[0].level == 2 and latest[0].findings == [{"rule": "r", "reason": "why"}]
    assert store.latest(["b", "missing"])[0].site_id == "b"


def test_begin_immediate_takes_the_write_lock_at_begin(tmp_path):
    path = tmp_path / "s.sqlite"
    SQLiteStore(path).close()
    other = sqlite3.connect(path, isolation_level=None)  # a writer that ignores the lock file
    other.execute("BEGIN IMMEDIATE")
    second = SQLiteStore(path, busy_timeout=0.2)
    started = time.perf_counter()
    # A deferred BEGIN would succeed here and fail only at its first write.
    with pytest.raises(sqlite3.OperationalError, match="locked"), second.transaction():
        pass
    assert time.perf_counter() - started >= 0.15  # it waited in the busy handler
    assert second.site_ids() == []  # WAL: readers are not blocked by the writer
    other.execute("ROLLBACK")
    with second.transaction():
        second.put_site(_site())
    second.close()


def test_writers_queue_on_the_lock_file_and_time_out_clearly(tmp_path):
    path = tmp_path / "s.sqlite"
    first, second = SQLiteStore(path), SQLiteStore(path, busy_timeout=0.2)
    with first.transaction():
        started = time.perf_counter()
        with pytest.raises(StoreError, match=r"database is locked.*s\.sqlite\.lock"):
            with second.transaction():
                pass
        assert time.perf_counter() - started >= 0.2
    with second.transaction():  # released at commit
        second.put_site(_site())
    first.close()
    second.close()


def test_read_only_open_of_a_missing_store_creates_nothing(tmp_path):
    # A missing store used to read as an empty one, so a mistyped --db said "holds
    # no site yet" (issue 13, item 9): now it is "no such store", and still creates nothing.
    path = tmp_path / "none" / "s.sqlite"
    for options in ({"create": False}, {"read_only": True}):
        with pytest.raises(StoreError, match=f"^no such store: {re.escape(str(path))}$"):
            open_store(path, **options)
    assert not path.exists() and not path.parent.exists()


def test_default_location_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    assert default_db_path() == tmp_path / "xdg" / "gprwarn" / "gprwarn.sqlite"
    monkeypatch.setenv("XDG_DATA_HOME", "relative/is/ignored")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_db_path() == tmp_path / "home" / ".local/share/gprwarn/gprwarn.sqlite"
    monkeypatch.delenv("XDG_DATA_HOME")
    assert default_db_path() == tmp_path / "home" / ".local/share/gprwarn/gprwarn.sqlite"


def test_db_resolution_order(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv("GPRWARN_DB", raising=False)
    assert resolve_db_path(None) == default_db_path()
    monkeypatch.setenv("GPRWARN_DB", str(tmp_path / "env.sqlite"))
    assert resolve_db_path(None) == tmp_path / "env.sqlite"
    assert resolve_db_path(tmp_path / "arg.sqlite") == tmp_path / "arg.sqlite"


def test_delete_site_takes_its_epochs_and_files_and_nothing_else(store):
    with store.transaction():
        for site_id in ("s1", "s2"):
            store.put_site(_site(site_id))
            store.put_epochs([_epoch(site_id, t) for t in (1_000, 2_000)])
            store.record_file(f"hash-{site_id}", f"{site_id}.nc", site_id, 2)
    with pytest.raises(StoreError, match="transaction"):
        store.delete_site("s1")
    with store.transaction():
        assert store.delete_site("s1") == 2
        assert store.delete_site("nowhere") == 0
    assert store.site_ids() == ["s2"]
    assert store.get_site("s1") is None and store.epochs("s1") == []
    assert not store.file_known("hash-s1") and store.file_known("hash-s2")
    assert len(store.epochs("s2")) == 2
    if isinstance(store, SQLiteStore):
        assert store._conn.execute("PRAGMA integrity_check").fetchone() == ("ok",)


def test_bulk_reads_answer_as_the_reads_of_one_site_do(store):
    # references, epoch_events and files: what status and copy-store read of many sites,
    # against the one-site reads (and, for files, what was recorded).
    with store.transaction(["a", "b", "c"]):
        for name in ("a", "b", "c"):
            site = _site(name)
            # Per-block arrays, as a real reference has: references() leaves them out.
            site.reference.update(
                region_positions=[[0.0, 1.0], [2.0, float("nan")]],
                anchor_ids=[4, 5],
                anchor_positions=[[9.0, 9.0], [8.0, 8.0]],
                center=[1.0, 2.0],
            )
            store.put_site(site)
        store.put_epochs([_epoch("a", 1_000), _epoch("a", 2_000, event=None), _epoch("b", 1_000)])
        store.record_file("h2", "b.nc", "b", 1)
        store.record_files([FileRecord("h1", "a.nc", "a", 2), FileRecord("h3", "b2.nc", "b", 4)])
    names = ["c", "a", "nowhere", "b"]
    want = {}
    for n in names:
        got = store.get_reference(n)
        if got is not None:
            assert "anchor_ids" in got[0]
            head = {k: v for k, v in got[0].items() if k not in REFERENCE_ARRAYS}
            want[n] = (head, got[1])
    assert store.references(names) == want
    assert want["a"][0]["center"] == [1.0, 2.0] and "region_positions" not in want["a"][0]
    # Many names (status over every site) are read another way on SQLite: same answer.
    assert store.references(names + [f"x{k}" for k in range(600)]) == want
    asked = {"a": 2_000, "b": 1_000, "c": 1_000, "nowhere": 5}
    assert store.epoch_events(asked) == {n: store.epoch_event(n, t) for n, t in asked.items()}
    assert store.epoch_events(asked) == {"a": None, "b": 0, "c": None, "nowhere": None}
    assert [(f.file_hash, f.path, f.n_epochs) for f in store.files("a")] == [("h1", "a.nc", 2)]
    assert store.files("b") == [
        FileRecord("h2", "b.nc", "b", 1),
        FileRecord("h3", "b2.nc", "b", 4),
    ]
    assert store.files("c") == [] and store.file_known("h3")


def test_a_store_from_before_the_forecast_is_migrated_on_both_backends(store_backend, store_url):
    # Schema version 2 (the movement channel, no forecast), written by hand, with an epoch.
    from gprwarn.store import postgres as pg
    from gprwarn.store import sqlite as lite
    from gprwarn.store.base import reference_head
    from gprwarn.store.rows import EPOCH_COLUMNS, epoch_values, site_values

    old_columns = EPOCH_COLUMNS.removesuffix(", forecast")
    row = epoch_values(_epoch(), 0.0)[:-1]
    if store_backend == "sqlite":
        conn: Any = sqlite3.connect(store_url, isolation_level=None)
        migrations, mark = lite.MIGRATIONS, "?"
    else:
        import psycopg

        conn = psycopg.connect(store_url, autocommit=True)
        migrations, mark = pg.MIGRATIONS, "%s"
    assert "forecast" in migrations[2]  # the forecast column is the third step
    conn.execute("CREATE TABLE schema_version (version INTEGER NOT NULL)")
    conn.execute("INSERT INTO schema_version VALUES (2)")
    for step in migrations[:2]:
        for statement in step.split(";"):
            if statement.strip():
                conn.execute(statement)
    site = _site()
    site.reference["anchor_ids"] = [4, 5]
    conn.execute(f"INSERT INTO sites VALUES ({', '.join([mark] * 6)})", site_values(site, 0.0)[:6])
    conn.execute(
        f"INSERT INTO epochs ({old_columns}) VALUES ({', '.join([mark] * len(row))})", row
    )
    conn.close()
    with open_store(store_url) as store:
        assert store.schema_version() == lite.SCHEMA_VERSION == pg.SCHEMA_VERSION
        # The sites stored before the reference's head had a column of its own got one.
        assert store.references(["s1"])["s1"][0] == reference_head(site.reference)
        assert store.get_reference("s1")[0]["anchor_ids"] == [4, 5]
        (summary,) = store.summaries("s1")
        assert summary.forecast == {}
        assert store.epochs("s1")[0].features["h1_longest_length"] == 21.8
        with store.transaction("s1"):
            store.set_forecast("s1", 1_000, {"critical_in": 2})
        assert store.latest(["s1"])[0].forecast == {"critical_in": 2}


def test_the_reference_head_is_the_reference_without_its_per_block_arrays():
    from dataclasses import fields, replace

    from gprwarn.core.state import Reference
    from gprwarn.store.base import reference_head

    assert set(REFERENCE_ARRAYS) <= {f.name for f in fields(Reference)}
    full = Reference(
        time_ns=5,
        h1_longest_length=17.3,
        h1_count=15.0,
        sigma=0.02,
        n_region=3,
        band=None,
        region_positions=[[0.0, 1.0], [1.0, 0.0], [2.0, 2.0]],
        anchor_ids=[9],
        anchor_positions=[[5.0, 5.0]],
        center=[1.0, 1.0],
    )
    head = Reference.from_dict(reference_head(full.to_dict()))
    assert head == replace(full, region_positions=None, anchor_ids=None, anchor_positions=None)
