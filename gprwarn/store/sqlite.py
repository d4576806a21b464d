"""The embedded store: one SQLite file, safe for several processes at once.

Why these settings:

- WAL journal: readers (``gprwarn status`` from cron) never block the writer
  and the writer never blocks them.
- Every write transaction starts with ``BEGIN IMMEDIATE``: it takes the write
  lock first, so a second writer waits in the busy handler (``busy_timeout``)
  instead of failing with "database is locked" when a deferred
  read-then-write transaction tries to upgrade its lock.
- Writers of one store also queue on an advisory lock file (``flock`` on
  ``<store>.lock``, POSIX only) before ``BEGIN IMMEDIATE``. SQLite's busy
  handler polls with sleeps that grow to 100 ms, so two busy ingest processes
  would spend most of their time asleep; the kernel wakes a ``flock`` waiter
  the moment the lock is released. The kernel also drops the lock of a
  killed process, so SIGKILL never leaves it held. Other SQLite clients that
  ignore the lock file are still serialised by SQLite itself.
- ``synchronous = NORMAL``: in WAL mode a crash of the process (even SIGKILL)
  or of the OS cannot corrupt the file; a power cut may lose the last
  committed transactions, which the next ``ingest`` of the same files puts
  back (ingest is idempotent).
- The schema has a version table and a list of migrations; a store written by
  a newer gprwarn is refused rather than misread.
"""

from __future__ import annotations

import json
import os
import sqlite3
import time as _time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gprwarn.exceptions import StoreError
from gprwarn.store.base import (
    Assessment,
    EpochRecord,
    EpochSummary,
    FileRecord,
    SiteRecord,
    Store,
)
from gprwarn.store.rows import (
    EPOCH_COLUMNS,
    RECORD_COLUMNS,
    REFERENCE_HEAD_VERSION,
    SITE_COLUMNS,
    SUMMARY_COLUMNS,
    epoch_values,
    record_from_row,
    reference_head_updates,
    site_from_row,
    site_values,
    summary_from_row,
    to_json,
)

try:
    import fcntl
except ImportError:  # not POSIX: SQLite's busy handler alone serialises writers
    fcntl = None  # type: ignore[assignment]

if TYPE_CHECKING:
    pass

#: Seconds a writer waits for another writer's lock before giving up.
BUSY_TIMEOUT_S = 120.0

#: migrations[i] takes the schema from version i to version i + 1.
MIGRATIONS: tuple[str, ...] = (
    """
    CREATE TABLE sites (
        site_id      TEXT PRIMARY KEY,
        reference_ns INTEGER NOT NULL,
        region_ids   BLOB NOT NULL,     -- int64 little-endian, nearest the centre first
        reference    TEXT NOT NULL,     -- JSON: gprwarn.rules.Reference
        settings     TEXT NOT NULL,     -- JSON: gprwarn.rules.WarningSettings
        created_at   REAL NOT NULL
    );
    CREATE TABLE epochs (
        site_id     TEXT NOT NULL REFERENCES sites(site_id),
        time_ns     INTEGER NOT NULL,
        digest      TEXT NOT NULL,      -- Survey.epoch_digest: equal exactly when content is
        source      TEXT NOT NULL,      -- the file it came from
        file_hash   TEXT NOT NULL,      -- sha256 of that file's bytes
        event       INTEGER,
        sigma       REAL,               -- position uncertainty of the epoch (m)
        dims        INTEGER NOT NULL,
        n_region    INTEGER NOT NULL,
        n_missing   INTEGER NOT NULL,
        positions   BLOB NOT NULL,      -- float64 (n_region, dims), region order, NaN = missing
        h0          BLOB NOT NULL,      -- float64 (k, 2) birth, death (inf allowed)
        h1          BLOB NOT NULL,
        features    TEXT NOT NULL,      -- JSON: gprwarn.topology.features
        truth       TEXT NOT NULL,      -- JSON: truth_* scalars of synthetic files
        level       INTEGER NOT NULL,   -- 0 OK, 1 WARNING, 2 CRITICAL, 3 UNKNOWN
        findings    TEXT NOT NULL,      -- JSON: the findings that raised the level
        ingested_at REAL NOT NULL,
        PRIMARY KEY (site_id, time_ns)
    ) WITHOUT ROWID;
    CREATE TABLE files (
        file_hash   TEXT PRIMARY KEY,
        path        TEXT NOT NULL,
        site_id     TEXT NOT NULL,
        n_epochs    INTEGER NOT NULL,
        ingested_at REAL NOT NULL
    );
    """,
    # The movement channel: registered block displacements and their noise (JSON).
    "ALTER TABLE epochs ADD COLUMN movement TEXT NOT NULL DEFAULT '{}'",
    # The site's forecast, JSON, on its latest epoch only (gprwarn.site.forecast).
    "ALTER TABLE epochs ADD COLUMN forecast TEXT NOT NULL DEFAULT '{}'",
    # The reference without its per-block arrays (rows.reference_head), what status
    # reads; the migration fills it for the sites already stored (rows.reference_head_updates).
    "ALTER TABLE sites ADD COLUMN reference_head TEXT",
)
SCHEMA_VERSION = len(MIGRATIONS)


class SQLiteStore(Store):
    """The SQLite store at ``path``.

    Parameters
    ----------
    path
        The database file.
    create
        Create the file when missing. When False a missing file is a
        :class:`StoreError` ("no such store"), so that a mistyped path is
        reported rather than read as an empty store.
    read_only
        Open for reading only (``status``, ``history``, ``report``): a missing
        file is "no such store", writes are refused, and a store in a directory
        this process cannot write is still read (see :meth:`_connect_read_only`).
    make_dirs
        Create the file's missing directories. :func:`gprwarn.store.open_store`
        asks for it only for the default location: a mistyped explicit path must
        not silently grow a tree.
    busy_timeout
        Seconds to wait for another process's write lock.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        create: bool = True,
        read_only: bool = False,
        make_dirs: bool = True,
        busy_timeout: float = BUSY_TIMEOUT_S,
    ):
        self.path = Path(path)
        self.read_only = read_only
        self._in_transaction = False
        self._lock_file: Any = None
        self._lock_path: Path | None = None
        self._busy_timeout = busy_timeout
        if read_only or not create:
            if not self.path.exists():
                raise StoreError(f"no such store: {self.path}")
        elif not self.path.parent.is_dir():
            if not make_dirs:
                raise StoreError(
                    f"{self.path}: no such directory: {self.path.parent} (only the "
                    "default store's directory is created; create it first)"
                )
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise StoreError(
                    f"{self.path}: cannot create the store's directory: {exc}"
                ) from None
        try:
            if read_only:
                self._conn = self._connect_read_only()
            else:
                self._lock_path = self.path.with_name(self.path.name + ".lock")
                # isolation_level=None: no implicit BEGIN; every write opens its own
                # BEGIN IMMEDIATE in transaction().
                self._conn = sqlite3.connect(
                    str(self.path), timeout=busy_timeout, isolation_level=None
                )
                self._conn.execute(f"PRAGMA busy_timeout = {int(busy_timeout * 1000)}")
                self._conn.execute("PRAGMA journal_mode = WAL")
                self._conn.execute("PRAGMA synchronous = NORMAL")
                self._conn.execute("PRAGMA foreign_keys = ON")
            self._migrate()
        except sqlite3.OperationalError as exc:
            # Permissions, a read-only directory, a directory given as the file...
            hint = ""
            if not read_only and not os.access(self.path.parent, os.W_OK):
                hint = f" (a writer needs to write its directory {self.path.parent})"
            raise StoreError(f"{self.path}: cannot open the store: {exc}{hint}") from None
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{self.path}: not a usable gprwarn store: {exc}") from None

    def _connect_read_only(self) -> sqlite3.Connection:
        """A connection for reading, also to a store in a directory this process cannot write.

        Where this process may write the directory and the file, the connection
        is an ordinary one (``mode=rw``: it never creates the file, and this
        class never writes through it): closing it removes the ``-wal`` and
        ``-shm`` files as a writer's does, rather than leaving them, owned by the
        reader's user, in the way of another user's ingest. Elsewhere
        ``mode=ro``. A reader of a WAL database needs the ``-shm`` file; when the
        last writer has closed it is gone, and ``mode=ro`` cannot create it in a
        read-only directory ("attempt to write a readonly database"). Then, and
        only when there is no ``-wal`` file with content (whose committed
        transactions ``immutable=1`` would not see), the file is opened
        immutable: no locks, no ``-shm``. No writer of this process's kind can be
        at work there: it would have made the ``-wal`` and ``-shm`` files.
        """
        uri = self.path.absolute().as_uri()
        wal = self.path.with_name(self.path.name + "-wal")
        if os.access(self.path.parent, os.W_OK) and os.access(self.path, os.W_OK):
            modes = ["mode=rw"]
        else:
            modes = ["mode=ro"]
            if not (wal.exists() and wal.stat().st_size > 0):
                modes.append("mode=ro&immutable=1")
        error: sqlite3.OperationalError | None = None
        for mode in modes:
            conn = sqlite3.connect(
                f"{uri}?{mode}", uri=True, timeout=self._busy_timeout, isolation_level=None
            )
            try:
                conn.execute(f"PRAGMA busy_timeout = {int(self._busy_timeout * 1000)}")
                conn.execute("SELECT count(*) FROM sqlite_master").fetchone()
                return conn
            except sqlite3.OperationalError as exc:
                conn.close()
                error = exc
        assert error is not None
        raise error

    # ------------------------------------------------------------ schema

    def schema_version(self) -> int:
        row = self._conn.execute(
            "SELECT name FROM sqlite_master WHERE type = 'table' AND name = 'schema_version'"
        ).fetchone()
        if row is None:
            return 0
        return int(self._conn.execute("SELECT version FROM schema_version").fetchone()[0])

    def _migrate(self) -> None:
        # Cheap check first: an up-to-date store takes no write lock at all.
        version = self.schema_version()
        if version == SCHEMA_VERSION:
            return
        if self.read_only:
            if version == 0:
                raise StoreError(f"{self.path}: not a gprwarn store (no schema version)")
            if version > SCHEMA_VERSION:
                raise StoreError(
                    f"{self.path}: schema version {version} is newer than this gprwarn "
                    f"understands ({SCHEMA_VERSION}); upgrade gprwarn"
                )
            raise StoreError(
                f"{self.path}: schema version {version} is older than this gprwarn's "
                f"({SCHEMA_VERSION}); run 'gprwarn ingest' once to upgrade the store"
            )
        with self.transaction():
            version = self.schema_version()  # again, under the lock: another process may have
            if version > SCHEMA_VERSION:
                raise StoreError(
                    f"{self.path}: schema version {version} is newer than this gprwarn "
                    f"understands ({SCHEMA_VERSION}); upgrade gprwarn"
                )
            if version == 0:
                self._conn.execute("CREATE TABLE schema_version (version INTEGER NOT NULL)")
                self._conn.execute("INSERT INTO schema_version VALUES (0)")
            for step in range(version, SCHEMA_VERSION):
                for statement in MIGRATIONS[step].split(";"):
                    if statement.strip():
                        self._conn.execute(statement)
                if step + 1 == REFERENCE_HEAD_VERSION:
                    rows = self._conn.execute("SELECT site_id, reference FROM sites").fetchall()
                    self._conn.executemany(
                        "UPDATE sites SET reference_head = ? WHERE site_id = ?",
                        reference_head_updates(rows),
                    )
                self._conn.execute("UPDATE schema_version SET version = ?", (step + 1,))

    # ------------------------------------------------------------ transactions

    @contextmanager
    def transaction(self, site_id: str | Sequence[str] | None = None) -> Iterator[None]:
        # site_id is ignored: SQLite has one write lock for the whole file.
        if self._in_transaction:
            raise StoreError("transactions do not nest")
        if self.read_only:
            raise StoreError(f"{self.path}: the store was opened read-only")
        self._lock()
        try:
            self._conn.execute("BEGIN IMMEDIATE")
            self._in_transaction = True
            try:
                yield
            except BaseException:
                self._conn.execute("ROLLBACK")
                raise
            else:
                self._conn.execute("COMMIT")
            finally:
                self._in_transaction = False
        finally:
            self._unlock()

    def _lock(self) -> None:
        if fcntl is None or self._lock_path is None:
            return
        if self._lock_file is None:
            try:
                self._lock_file = open(self._lock_path, "a+b")  # kept open for the store's life
            except OSError as exc:
                raise StoreError(
                    f"{self.path}: cannot open the writers' lock file {self._lock_path}: "
                    f"{exc.strerror}"
                ) from None
        # Poll finely (0.5 ms) rather than block, so a writer that hangs holding
        # the lock turns into a clear error after busy_timeout, as SQLite's would.
        deadline = _time.monotonic() + self._busy_timeout
        while True:
            try:
                fcntl.flock(self._lock_file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
                return
            except BlockingIOError:
                if _time.monotonic() > deadline:
                    raise StoreError(
                        f"{self.path}: database is locked: another writer has held "
                        f"{self._lock_path.name} for more than {self._busy_timeout:g} s"
                    ) from None
                _time.sleep(0.0005)

    def _unlock(self) -> None:
        if self._lock_file is not None:
            fcntl.flock(self._lock_file.fileno(), fcntl.LOCK_UN)

    def _require_transaction(self) -> None:
        if not self._in_transaction:
            raise StoreError("writes must happen inside store.transaction()")

    # ------------------------------------------------------------ sites

    def site_ids(self) -> list[str]:
        rows = self._conn.execute("SELECT site_id FROM sites ORDER BY site_id").fetchall()
        return [r[0] for r in rows]

    def get_site(self, site_id: str) -> SiteRecord | None:
        row = self._conn.execute(
            f"SELECT {SITE_COLUMNS} FROM sites WHERE site_id = ?", (site_id,)
        ).fetchone()
        return None if row is None else site_from_row(row)

    def get_reference(self, site_id: str) -> tuple[dict[str, Any], dict[str, Any]] | None:
        row = self._conn.execute(
            "SELECT reference, settings FROM sites WHERE site_id = ?", (site_id,)
        ).fetchone()
        return None if row is None else (json.loads(row[0]), json.loads(row[1]))

    def references(
        self, site_ids: Sequence[str]
    ) -> dict[str, tuple[dict[str, Any], dict[str, Any]]]:
        # One query: a few sites by name, many (status over all) by reading them all,
        # which stays under SQLite's limit on bound parameters.
        wanted = list(dict.fromkeys(site_ids))
        query = "SELECT site_id, COALESCE(reference_head, reference), settings FROM sites"
        if len(wanted) <= 500:
            query += f" WHERE site_id IN ({', '.join('?' * len(wanted))})"
            rows = self._conn.execute(query, wanted).fetchall()
        else:
            keep = set(wanted)
            rows = [r for r in self._conn.execute(query).fetchall() if r[0] in keep]
        return {r[0]: (json.loads(r[1]), json.loads(r[2])) for r in rows}

    def put_site(self, site: SiteRecord) -> None:
        self._require_transaction()
        values = site_values(site, _time.time())
        self._conn.execute(f"INSERT INTO sites VALUES ({', '.join(['?'] * len(values))})", values)

    # ------------------------------------------------------------ epochs

    def epoch_digests(self, site_id: str, times_ns: Sequence[int]) -> dict[int, tuple[str, str]]:
        out: dict[int, tuple[str, str]] = {}
        for t in times_ns:
            row = self._conn.execute(
                "SELECT digest, source FROM epochs WHERE site_id = ? AND time_ns = ?",
                (site_id, int(t)),
            ).fetchone()
            if row is not None:
                out[int(t)] = (row[0], row[1])
        return out

    def put_epochs(self, records: Sequence[EpochRecord], *, replace: bool = False) -> None:
        self._require_transaction()
        now = _time.time()
        for r in records:
            if replace:
                # The file an old version came from no longer describes the store:
                # forget its hash, so ingesting it again is not skipped as unchanged.
                self._conn.execute(
                    "DELETE FROM files WHERE file_hash IN (SELECT file_hash FROM epochs "
                    "WHERE site_id = ? AND time_ns = ?)",
                    (r.site_id, int(r.time_ns)),
                )
            self._conn.execute(
                f"INSERT {'OR REPLACE ' if replace else ''}INTO epochs ({EPOCH_COLUMNS}) "
                f"VALUES ({', '.join('?' * len(EPOCH_COLUMNS.split(',')))})",
                epoch_values(r, now),
            )

    def summaries(
        self, site_id: str, *, since_ns: int | None = None, lookback: int = 0
    ) -> list[EpochSummary]:
        if since_ns is None:
            rows = self._conn.execute(
                f"SELECT {SUMMARY_COLUMNS} FROM epochs WHERE site_id = ? ORDER BY time_ns",
                (site_id,),
            ).fetchall()
            return [summary_from_row(r) for r in rows]
        before = self._conn.execute(
            f"SELECT {SUMMARY_COLUMNS} FROM epochs WHERE site_id = ? AND time_ns < ? "
            "ORDER BY time_ns DESC LIMIT ?",
            (site_id, int(since_ns), int(lookback)),
        ).fetchall()
        after = self._conn.execute(
            f"SELECT {SUMMARY_COLUMNS} FROM epochs WHERE site_id = ? AND time_ns >= ? "
            "ORDER BY time_ns",
            (site_id, int(since_ns)),
        ).fetchall()
        return [summary_from_row(r) for r in [*reversed(before), *after]]

    def epoch_event(self, site_id: str, time_ns: int) -> int | None:
        row = self._conn.execute(
            "SELECT event FROM epochs WHERE site_id = ? AND time_ns = ?", (site_id, int(time_ns))
        ).fetchone()
        return None if row is None or row[0] is None else int(row[0])

    def epochs(self, site_id: str) -> list[EpochRecord]:
        rows = self._conn.execute(
            f"SELECT {RECORD_COLUMNS} FROM epochs WHERE site_id = ? ORDER BY time_ns",
            (site_id,),
        ).fetchall()
        return [record_from_row(r) for r in rows]

    def set_assessments(self, site_id: str, assessments: Sequence[Assessment]) -> None:
        self._require_transaction()
        self._conn.executemany(
            "UPDATE epochs SET level = ?, findings = ? WHERE site_id = ? AND time_ns = ?",
            [(int(a.level), to_json(a.findings), site_id, int(a.time_ns)) for a in assessments],
        )

    def set_forecast(self, site_id: str, time_ns: int, forecast: dict[str, Any]) -> None:
        self._require_transaction()
        self._conn.execute(
            "UPDATE epochs SET forecast = '{}' "
            "WHERE site_id = ? AND time_ns <> ? AND forecast <> '{}'",
            (site_id, int(time_ns)),
        )
        self._conn.execute(
            "UPDATE epochs SET forecast = ? WHERE site_id = ? AND time_ns = ?",
            (to_json(forecast), site_id, int(time_ns)),
        )

    # ------------------------------------------------------------ files

    def delete_site(self, site_id: str) -> int:
        self._require_transaction()
        gone = self._conn.execute("DELETE FROM epochs WHERE site_id = ?", (site_id,)).rowcount
        self._conn.execute("DELETE FROM files WHERE site_id = ?", (site_id,))
        self._conn.execute("DELETE FROM sites WHERE site_id = ?", (site_id,))
        return int(gone)

    def file_known(self, file_hash: str) -> bool:
        row = self._conn.execute("SELECT 1 FROM files WHERE file_hash = ?", (file_hash,))
        return row.fetchone() is not None

    def record_file(self, file_hash: str, path: str, site_id: str, n_epochs: int) -> None:
        self._require_transaction()
        self._conn.execute(
            "INSERT OR REPLACE INTO files VALUES (?, ?, ?, ?, ?)",
            (file_hash, path, site_id, int(n_epochs), _time.time()),
        )

    def files(self, site_id: str) -> list[FileRecord]:
        rows = self._conn.execute(
            "SELECT file_hash, path, site_id, n_epochs FROM files WHERE site_id = ? "
            "ORDER BY file_hash",
            (site_id,),
        ).fetchall()
        return [FileRecord(r[0], r[1], r[2], int(r[3])) for r in rows]

    # ------------------------------------------------------------ status

    def latest(self, site_ids: Sequence[str] | None = None) -> list[EpochSummary]:
        # One indexed lookup per site (the primary key is (site_id, time_ns)),
        # so status stays fast however long the history grows.
        query = (
            f"SELECT {SUMMARY_COLUMNS} FROM epochs e WHERE site_id = ? "
            "ORDER BY time_ns DESC LIMIT 1"
        )
        wanted = self.site_ids() if site_ids is None else list(site_ids)
        out = []
        for site_id in wanted:
            row = self._conn.execute(query, (site_id,)).fetchone()
            if row is not None:
                out.append(summary_from_row(row))
        return out

    def integrity_check(self) -> str:
        """SQLite's own ``PRAGMA integrity_check`` answer ("ok" when sound)."""
        return str(self._conn.execute("PRAGMA integrity_check").fetchone()[0])

    def close(self) -> None:
        self._conn.close()
        if self._lock_file is not None:
            self._lock_file.close()
            self._lock_file = None
