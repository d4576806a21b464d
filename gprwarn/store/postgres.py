"""The server store: one PostgreSQL database shared by many ingest hosts and dashboards.

The schema, the migrations' semantics and the encodings are the SQLite
store's (:mod:`gprwarn.store.sqlite`), so a store can move between the two
without translation:

- arrays are ``bytea``, little-endian float64 (block ids int64), as SQLite's
  blobs;
- JSON is the very text the SQLite store writes, in ``text`` columns:
  features may be NaN by definition and ``jsonb`` rejects NaN and Infinity;
- a ``schema_version`` table and a list of migrations, applied in one
  transaction under an exclusive lock; a store written by a newer gprwarn is
  refused rather than misread.

Locking. Every write transaction takes an advisory transaction lock at its
start (PostgreSQL drops it at commit, at rollback and when the connection
dies, so a killed writer never leaves it held):

- a transaction for a site (``store.transaction(site_id)``, what ingest uses)
  takes the store's global lock *shared* and the site's lock exclusive: two
  writers of the same site serialise, whatever host they run on, and writers
  of different sites never wait for each other;
- a transaction without a site (migrations) takes the global lock
  exclusive, so it waits for every writer and every writer waits for it.

Statements run at PostgreSQL's default isolation, READ COMMITTED: each one
sees everything committed before it began, so a writer that waited for a
site's lock reads what the previous holder committed.

The password comes from ``PGPASSWORD`` or ``~/.pgpass`` (libpq reads them) or
the URL itself; messages name the store by its URL with any password removed
(:func:`redact_url`).
"""

from __future__ import annotations

import hashlib
import json
import time as _time
import urllib.parse
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any

from gprwarn.exceptions import StoreConfigError, StoreConnectError, StoreError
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

#: Seconds to wait for the server to answer a connection.
CONNECT_TIMEOUT_S = 10

#: What to say when the driver is missing.
NEEDS_DRIVER = "PostgreSQL store needs psycopg 3: pip install 'gprwarn[postgres]'"

#: migrations[i] takes the schema from version i to version i + 1; the same
#: steps, tables and columns as :data:`gprwarn.store.sqlite.MIGRATIONS`.
MIGRATIONS: tuple[str, ...] = (
    """
    CREATE TABLE sites (
        site_id      TEXT PRIMARY KEY,
        reference_ns BIGINT NOT NULL,
        region_ids   BYTEA NOT NULL,              -- int64 little-endian, nearest the centre first
        reference    TEXT NOT NULL,               -- JSON: gprwarn.rules.Reference
        settings     TEXT NOT NULL,               -- JSON: gprwarn.rules.WarningSettings
        created_at   DOUBLE PRECISION NOT NULL
    );
    CREATE TABLE epochs (
        site_id     TEXT NOT NULL REFERENCES sites(site_id),
        time_ns     BIGINT NOT NULL,
        digest      TEXT NOT NULL,
        source      TEXT NOT NULL,
        file_hash   TEXT NOT NULL,
        event       BIGINT,
        sigma       DOUBLE PRECISION,
        dims        INTEGER NOT NULL,
        n_region    INTEGER NOT NULL,
        n_missing   INTEGER NOT NULL,
        positions   BYTEA NOT NULL,               -- float64 little-endian (n_region, dims)
        h0          BYTEA NOT NULL,
        h1          BYTEA NOT NULL,
        features    TEXT NOT NULL,                -- JSON text: NaN and Infinity allowed
        truth       TEXT NOT NULL,
        level       INTEGER NOT NULL,
        findings    TEXT NOT NULL,
        ingested_at DOUBLE PRECISION NOT NULL,
        PRIMARY KEY (site_id, time_ns)
    );
    CREATE TABLE files (
        file_hash   TEXT PRIMARY KEY,
        path        TEXT NOT NULL,
        site_id     TEXT NOT NULL,
        n_epochs    INTEGER NOT NULL,
        ingested_at DOUBLE PRECISION NOT NULL
    );
    CREATE INDEX files_site ON files (site_id);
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

#: SQLSTATE classes of a server that answers but cannot do the work: insufficient
#: resources (disk full, out of memory, too many connections), operator
#: intervention (shutting down, statement cancelled), system error (I/O).
UNUSABLE_CLASSES = ("53", "57", "58")
#: Single SQLSTATEs of the same kind: a read-only session (a standby), no privilege.
UNUSABLE_STATES = ("25006", "42501")


def redact_url(url: str) -> str:
    """``url`` with any password removed (from the user part and from the query)."""
    parts = urllib.parse.urlsplit(url)
    netloc = parts.netloc
    if "@" in netloc:
        user, _, host = netloc.rpartition("@")
        netloc = f"{user.partition(':')[0]}@{host}"
    query = "&".join(
        item
        for item in parts.query.split("&")
        if item and item.partition("=")[0].lower() != "password"
    )
    return urllib.parse.urlunsplit((parts.scheme, netloc, parts.path, query, parts.fragment))


def lock_key(name: str) -> int:
    """A stable signed 64-bit advisory-lock key for ``name`` (the same on every host).

    Python's ``hash()`` is salted per process, so it cannot serve: two hosts
    must agree on the key of a site.
    """
    digest = hashlib.sha256(f"gprwarn:{name}".encode()).digest()
    return int.from_bytes(digest[:8], "little", signed=True)


#: The key of the store-wide lock (migrations exclusive, site writers shared).
GLOBAL_LOCK = lock_key("store")


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


class PostgresStore(Store):
    """The PostgreSQL store at ``url`` (``postgresql://user@host:port/dbname``).

    Parameters
    ----------
    url
        A libpq connection URI (``postgresql://`` or ``postgres://``).
    create
        Create the schema in a database that has none. When False a database
        without it is a :class:`StoreError` ("no such store"), so a mistyped
        database name is reported rather than read as an empty store.
    read_only
        Open for reading only (``status``, ``history``, ``report``): the
        session is read-only, nothing is created and writes are refused.

    Raises
    ------
    StoreConfigError
        psycopg 3 is not installed.
    StoreError
        The server cannot be reached or the database is not a usable store;
        the message names the store by its URL, password removed.
    """

    def __init__(self, url: str, *, create: bool = True, read_only: bool = False):
        try:
            import psycopg
        except ImportError:
            raise StoreConfigError(NEEDS_DRIVER) from None
        self.url = url
        self.name = redact_url(url)
        self.read_only = read_only
        self._in_transaction = False
        self._psycopg = psycopg
        try:
            # autocommit: no implicit BEGIN; every write opens its own transaction
            # in transaction(), and reads see the latest commits.
            self._conn = psycopg.connect(url, autocommit=True, connect_timeout=CONNECT_TIMEOUT_S)
        except psycopg.Error as exc:
            # A wrong host, port, database, user or password, or a malformed URL: what
            # the command was given cannot reach a store (StoreConnectError, a usage error).
            message = f"{self.name}: cannot connect to the store: {_one_line(exc)}"
            raise StoreConnectError(message) from None
        try:
            if read_only:
                self._execute("SET default_transaction_read_only = on")
            self._migrate(create=create and not read_only)
        except psycopg.Error as exc:
            self._conn.close()
            message = f"{self.name}: not a usable gprwarn store: {_one_line(exc)}"
            raise StoreError(message) from None
        except BaseException:
            self._conn.close()
            raise

    # ------------------------------------------------------------ schema

    def schema_version(self) -> int:
        # pg_tables by a query, not to_regclass(): a query reads the catalog as of its
        # own start, so a process that waited for the migration lock sees the tables
        # the holder committed (to_regclass may answer from a stale catalog cache).
        row = self._execute(
            "SELECT count(*) FROM pg_catalog.pg_tables "
            "WHERE schemaname = current_schema() AND tablename = 'schema_version'"
        ).fetchone()
        if row is None or not row[0]:
            return 0
        got = self._execute("SELECT version FROM schema_version").fetchone()
        return 0 if got is None else int(got[0])

    def _migrate(self, *, create: bool) -> None:
        # Cheap check first: an up-to-date store takes no lock at all.
        version = self.schema_version()
        if version == SCHEMA_VERSION:
            return
        if version > SCHEMA_VERSION:
            raise StoreError(
                f"{self.name}: schema version {version} is newer than this gprwarn "
                f"understands ({SCHEMA_VERSION}); upgrade gprwarn"
            )
        if version == 0 and not create:
            if self.read_only:
                raise StoreError(f"{self.name}: not a gprwarn store (no schema version)")
            raise StoreError(f"no such store: {self.name}")
        if self.read_only:
            raise StoreError(
                f"{self.name}: schema version {version} is older than this gprwarn's "
                f"({SCHEMA_VERSION}); run 'gprwarn ingest' once to upgrade the store"
            )
        with self.transaction():  # no site: the global lock, exclusive
            version = self.schema_version()  # again, under the lock: another host may have
            if version > SCHEMA_VERSION:
                raise StoreError(
                    f"{self.name}: schema version {version} is newer than this gprwarn "
                    f"understands ({SCHEMA_VERSION}); upgrade gprwarn"
                )
            if version == 0:
                self._execute("CREATE TABLE schema_version (version INTEGER NOT NULL)")
                self._execute("INSERT INTO schema_version VALUES (0)")
            for step in range(version, SCHEMA_VERSION):
                for statement in MIGRATIONS[step].split(";"):
                    if statement.strip():
                        self._execute(statement)
                if step + 1 == REFERENCE_HEAD_VERSION:
                    rows = self._execute("SELECT site_id, reference FROM sites").fetchall()
                    for values in reference_head_updates(rows):
                        self._execute(
                            "UPDATE sites SET reference_head = %s WHERE site_id = %s", values
                        )
                self._execute("UPDATE schema_version SET version = %s", (step + 1,))

    # ------------------------------------------------------------ transactions

    @contextmanager
    def transaction(self, site_id: str | Sequence[str] | None = None) -> Iterator[None]:
        if self._in_transaction:
            raise StoreError("transactions do not nest")
        if self.read_only:
            raise StoreError(f"{self.name}: the store was opened read-only")
        sites = [site_id] if isinstance(site_id, str) else list(site_id or [])
        # BEGIN, COMMIT and ROLLBACK by hand rather than psycopg's transaction block:
        # that one logs a warning (printed on stderr when the application has no
        # logging set up) when it cannot roll back on a connection the server closed,
        # and a lost connection must be one line.
        self._execute("BEGIN")
        try:
            if sites:
                self._execute("SELECT pg_advisory_xact_lock_shared(%s)", (GLOBAL_LOCK,))
                # Sorted: two writers of overlapping site sets cannot deadlock.
                for key in sorted({lock_key(f"site:{s}") for s in sites}):
                    self._execute("SELECT pg_advisory_xact_lock(%s)", (key,))
            else:
                self._execute("SELECT pg_advisory_xact_lock(%s)", (GLOBAL_LOCK,))
            self._in_transaction = True
            try:
                yield
            finally:
                self._in_transaction = False
        except BaseException:
            if not (self._conn.closed or self._conn.broken):
                self._execute("ROLLBACK")
            # A lost connection leaves nothing to roll back: the server aborts the
            # transaction of a session that ends, whatever ended it.
            raise
        self._execute("COMMIT")

    def _execute(self, query: str, params: Sequence[Any] | None = None) -> Any:
        """``self._conn.execute``, a lost or unusable server turned into a :class:`StoreError`."""
        with self._errors():
            return self._conn.execute(query, params)

    @contextmanager
    def _errors(self) -> Iterator[None]:
        """Raise the :class:`StoreError` a server error in the block means, if any."""
        try:
            yield
        except self._psycopg.Error as exc:
            error = self._store_error(exc)
            if error is None:
                raise
            raise error from None

    def _store_error(self, exc: BaseException) -> StoreError | None:
        """The :class:`StoreError` a server error means, or None for one that is a bug here.

        The connection lost (the server restarted or went away, the session was
        terminated) or a server that answers but cannot do the work (out of disk,
        shutting down, a read-only standby, no privilege) is the store's failure:
        the batch stops with one line naming the store. Any other error (a
        constraint, a lock timeout a caller set) is left as it is.
        """
        state = getattr(exc, "sqlstate", None) or ""
        if self._conn.closed or self._conn.broken or state[:2] == "08":
            return StoreError(f"{self.name}: lost the connection to the store: {_one_line(exc)}")
        if state[:2] in UNUSABLE_CLASSES or state in UNUSABLE_STATES:
            return StoreError(f"{self.name}: the store cannot be used: {_one_line(exc)}")
        return None

    def _require_transaction(self) -> None:
        if not self._in_transaction:
            raise StoreError("writes must happen inside store.transaction()")

    # ------------------------------------------------------------ sites

    def site_ids(self) -> list[str]:
        rows = self._execute("SELECT site_id FROM sites ORDER BY site_id").fetchall()
        return [r[0] for r in rows]

    def get_site(self, site_id: str) -> SiteRecord | None:
        row = self._execute(
            f"SELECT {SITE_COLUMNS} FROM sites WHERE site_id = %s", (site_id,)
        ).fetchone()
        return None if row is None else site_from_row(row)

    def get_reference(self, site_id: str) -> tuple[dict[str, Any], dict[str, Any]] | None:
        row = self._execute(
            "SELECT reference, settings FROM sites WHERE site_id = %s", (site_id,)
        ).fetchone()
        return None if row is None else (json.loads(row[0]), json.loads(row[1]))

    def references(
        self, site_ids: Sequence[str]
    ) -> dict[str, tuple[dict[str, Any], dict[str, Any]]]:
        # One query for every site: status over a thousand sites must not pay a
        # round trip to the server for each.
        rows = self._execute(
            "SELECT site_id, COALESCE(reference_head, reference), settings FROM sites "
            "WHERE site_id = ANY(%s::text[])",
            (list(site_ids),),
        ).fetchall()
        return {r[0]: (json.loads(r[1]), json.loads(r[2])) for r in rows}

    def put_site(self, site: SiteRecord) -> None:
        self._require_transaction()
        values = site_values(site, _time.time())
        self._execute(f"INSERT INTO sites VALUES ({', '.join(['%s'] * len(values))})", values)

    # ------------------------------------------------------------ epochs

    def epoch_digests(self, site_id: str, times_ns: Sequence[int]) -> dict[int, tuple[str, str]]:
        rows = self._execute(
            # bigint[] whatever array type a driver version picks for Python ints
            # (a numeric[] would cast the key and bypass its index).
            "SELECT time_ns, digest, source FROM epochs "
            "WHERE site_id = %s AND time_ns = ANY(%s::bigint[])",
            (site_id, [int(t) for t in times_ns]),
        ).fetchall()
        return {int(r[0]): (r[1], r[2]) for r in rows}

    def put_epochs(self, records: Sequence[EpochRecord], *, replace: bool = False) -> None:
        self._require_transaction()
        now = _time.time()
        names = [c.strip() for c in EPOCH_COLUMNS.split(",")]
        conflict = ""
        if replace:
            updates = ", ".join(f"{c} = EXCLUDED.{c}" for c in names[2:])
            conflict = f" ON CONFLICT (site_id, time_ns) DO UPDATE SET {updates}"
        insert = (
            f"INSERT INTO epochs ({EPOCH_COLUMNS}) VALUES ({', '.join(['%s'] * len(names))})"
            f"{conflict}"
        )
        # executemany: psycopg pipelines the statements, one round trip for them all
        # rather than one per epoch (what copy-store's thousands of epochs need).
        with self._conn.cursor() as cursor, self._errors():
            if replace:
                # The file an old version came from no longer describes the store:
                # forget its hash, so ingesting it again is not skipped as unchanged.
                cursor.executemany(
                    "DELETE FROM files WHERE file_hash IN (SELECT file_hash FROM epochs "
                    "WHERE site_id = %s AND time_ns = %s)",
                    [(r.site_id, int(r.time_ns)) for r in records],
                )
            cursor.executemany(insert, [epoch_values(r, now) for r in records])

    def summaries(
        self, site_id: str, *, since_ns: int | None = None, lookback: int = 0
    ) -> list[EpochSummary]:
        if since_ns is None:
            rows = self._execute(
                f"SELECT {SUMMARY_COLUMNS} FROM epochs WHERE site_id = %s ORDER BY time_ns",
                (site_id,),
            ).fetchall()
            return [summary_from_row(r) for r in rows]
        before = self._execute(
            f"SELECT {SUMMARY_COLUMNS} FROM epochs WHERE site_id = %s AND time_ns < %s "
            "ORDER BY time_ns DESC LIMIT %s",
            (site_id, int(since_ns), int(lookback)),
        ).fetchall()
        after = self._execute(
            f"SELECT {SUMMARY_COLUMNS} FROM epochs WHERE site_id = %s AND time_ns >= %s "
            "ORDER BY time_ns",
            (site_id, int(since_ns)),
        ).fetchall()
        return [summary_from_row(r) for r in [*reversed(before), *after]]

    def epoch_event(self, site_id: str, time_ns: int) -> int | None:
        row = self._execute(
            "SELECT event FROM epochs WHERE site_id = %s AND time_ns = %s",
            (site_id, int(time_ns)),
        ).fetchone()
        return None if row is None or row[0] is None else int(row[0])

    def epoch_events(self, times_ns: Mapping[str, int]) -> dict[str, int | None]:
        sites = list(times_ns)
        rows = self._execute(
            "SELECT e.site_id, e.event "
            "FROM unnest(%s::text[], %s::bigint[]) AS w(site_id, time_ns) "
            "JOIN epochs e ON e.site_id = w.site_id AND e.time_ns = w.time_ns",
            (sites, [int(times_ns[s]) for s in sites]),
        ).fetchall()
        events: dict[str, int | None] = dict.fromkeys(sites)
        events.update({r[0]: None if r[1] is None else int(r[1]) for r in rows})
        return events

    def epochs(self, site_id: str) -> list[EpochRecord]:
        rows = self._execute(
            f"SELECT {RECORD_COLUMNS} FROM epochs WHERE site_id = %s ORDER BY time_ns",
            (site_id,),
        ).fetchall()
        return [record_from_row(r) for r in rows]

    def set_assessments(self, site_id: str, assessments: Sequence[Assessment]) -> None:
        self._require_transaction()
        with self._conn.cursor() as cursor, self._errors():
            cursor.executemany(
                "UPDATE epochs SET level = %s, findings = %s WHERE site_id = %s AND time_ns = %s",
                [
                    (int(a.level), to_json(a.findings), site_id, int(a.time_ns))
                    for a in assessments
                ],
            )

    def set_forecast(self, site_id: str, time_ns: int, forecast: dict[str, Any]) -> None:
        self._require_transaction()
        self._conn.execute(
            "UPDATE epochs SET forecast = '{}' "
            "WHERE site_id = %s AND time_ns <> %s AND forecast <> '{}'",
            (site_id, int(time_ns)),
        )
        self._conn.execute(
            "UPDATE epochs SET forecast = %s WHERE site_id = %s AND time_ns = %s",
            (to_json(forecast), site_id, int(time_ns)),
        )

    # ------------------------------------------------------------ files

    def delete_site(self, site_id: str) -> int:
        self._require_transaction()
        gone = self._execute("DELETE FROM epochs WHERE site_id = %s", (site_id,)).rowcount
        self._execute("DELETE FROM files WHERE site_id = %s", (site_id,))
        self._execute("DELETE FROM sites WHERE site_id = %s", (site_id,))
        return int(gone)

    def file_known(self, file_hash: str) -> bool:
        row = self._execute("SELECT 1 FROM files WHERE file_hash = %s", (file_hash,))
        return row.fetchone() is not None

    def record_file(self, file_hash: str, path: str, site_id: str, n_epochs: int) -> None:
        self.record_files([FileRecord(file_hash, path, site_id, n_epochs)])

    def record_files(self, files: Sequence[FileRecord]) -> None:
        self._require_transaction()
        now = _time.time()
        with self._conn.cursor() as cursor, self._errors():
            cursor.executemany(
                "INSERT INTO files VALUES (%s, %s, %s, %s, %s) ON CONFLICT (file_hash) DO UPDATE "
                "SET path = EXCLUDED.path, site_id = EXCLUDED.site_id, "
                "n_epochs = EXCLUDED.n_epochs, ingested_at = EXCLUDED.ingested_at",
                [(f.file_hash, f.path, f.site_id, int(f.n_epochs), now) for f in files],
            )

    def files(self, site_id: str) -> list[FileRecord]:
        rows = self._execute(
            "SELECT file_hash, path, site_id, n_epochs FROM files WHERE site_id = %s "
            "ORDER BY file_hash",
            (site_id,),
        ).fetchall()
        return [FileRecord(r[0], r[1], r[2], int(r[3])) for r in rows]

    # ------------------------------------------------------------ status

    def latest(self, site_ids: Sequence[str] | None = None) -> list[EpochSummary]:
        # One query, one index lookup per site (the primary key is (site_id,
        # time_ns)), whatever the history's length and without a round trip each.
        columns = ", ".join(f"e.{c.strip()}" for c in SUMMARY_COLUMNS.split(","))
        latest_of = (
            f"CROSS JOIN LATERAL (SELECT {SUMMARY_COLUMNS} FROM epochs "
            "WHERE epochs.site_id = w.site_id ORDER BY time_ns DESC LIMIT 1) e"
        )
        if site_ids is None:
            rows = self._execute(
                f"SELECT {columns} FROM sites w {latest_of} ORDER BY w.site_id"
            ).fetchall()
        else:
            rows = self._execute(
                f"SELECT {columns} FROM unnest(%s::text[]) WITH ORDINALITY AS w(site_id, n) "
                f"{latest_of} ORDER BY w.n",
                (list(site_ids),),
            ).fetchall()
        return [summary_from_row(r) for r in rows]

    def close(self) -> None:
        self._conn.close()
