"""Where gprwarn keeps sites and epochs: the interface, its backends and how one is chosen.

:class:`~gprwarn.store.base.Store` is the interface the rest of gprwarn talks
to; :data:`BACKENDS` is the one registry of its implementations, each imported
only when a store of its kind is opened: the embedded SQLite store
(:mod:`gprwarn.store.sqlite`, the default) and the PostgreSQL store
(:mod:`gprwarn.store.postgres`, psycopg 3 from the ``postgres`` extra).

A store is named (``--db``, ``$GPRWARN_DB``) by a plain path (an SQLite
file), ``sqlite:///absolute/path``, or a libpq URL
``postgresql://user@host:port/dbname`` (``postgres://`` too).
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path

from gprwarn.exceptions import StoreConfigError, StoreError
from gprwarn.store.base import (
    Assessment,
    EpochRecord,
    EpochSummary,
    FileRecord,
    SiteRecord,
    Store,
)

#: URL scheme -> "module:class" of its :class:`Store` implementation; a plain
#: path is an SQLite file.
BACKENDS: dict[str, str] = {
    "sqlite": "gprwarn.store.sqlite:SQLiteStore",
    "postgresql": "gprwarn.store.postgres:PostgresStore",
    "postgres": "gprwarn.store.postgres:PostgresStore",
}

__all__ = [
    "BACKENDS",
    "Assessment",
    "EpochRecord",
    "EpochSummary",
    "FileRecord",
    "SiteRecord",
    "Store",
    "StoreConfigError",
    "StoreError",
    "default_db_path",
    "open_store",
    "resolve_db",
    "resolve_db_path",
    "split_db",
    "store_name",
]


def default_db_path() -> Path:
    """Where the store lives when neither ``--db`` nor ``GPRWARN_DB`` is given.

    ``$XDG_DATA_HOME/gprwarn/gprwarn.sqlite``, falling back to
    ``~/.local/share/gprwarn/gprwarn.sqlite`` (the XDG base directory default).
    """
    data_home = os.environ.get("XDG_DATA_HOME")
    # XDG: a relative path is invalid and must be ignored.
    base = Path(data_home) if data_home and os.path.isabs(data_home) else None
    if base is None:
        base = Path.home() / ".local" / "share"
    return base / "gprwarn" / "gprwarn.sqlite"


def resolve_db(db: str | os.PathLike[str] | None = None) -> str:
    """The store's name as given: ``db`` if given, else ``$GPRWARN_DB``, else the default path.

    A URL is returned untouched (a :class:`~pathlib.Path` would fold its ``//``).
    """
    if db:
        return os.fspath(db)
    env = os.environ.get("GPRWARN_DB")
    if env:
        return env
    return str(default_db_path())


def split_db(location: str) -> tuple[str, str]:
    """``(scheme, target)`` of a store name: ``("sqlite", path)`` or ``("postgresql", url)``.

    Raises
    ------
    StoreConfigError
        A URL whose scheme no backend knows.
    """
    scheme, sep, rest = location.partition("://")
    if not sep or not scheme.isascii() or not scheme.replace("+", "").isalnum():
        return "sqlite", location  # a plain path, whatever it holds
    scheme = scheme.lower()
    if scheme not in BACKENDS:
        known = ", ".join(f"{name}://" for name in BACKENDS)
        raise StoreConfigError(
            f"{location}: unknown store URL scheme {scheme!r} (use {known}, or a plain path "
            "for an SQLite file)"
        )
    if scheme == "sqlite":
        # sqlite:///abs/path, as file:///abs/path: the host part is empty.
        host, _, path = rest.partition("/")
        if host or not path:
            raise StoreConfigError(
                f"{location}: an SQLite URL is sqlite:///absolute/path (no host)"
            )
        return "sqlite", "/" + path
    return "postgresql", location


def store_name(db: str | os.PathLike[str] | None = None) -> str:
    """How messages name the store: its path, or its URL with any password removed."""
    location = resolve_db(db)
    try:
        scheme, target = split_db(location)
    except StoreConfigError:
        scheme, target = "postgresql", location  # redact whatever it holds
    if scheme == "sqlite":
        return target
    from gprwarn.store.postgres import redact_url

    return redact_url(target)


def resolve_db_path(db: str | os.PathLike[str] | None = None) -> Path:
    """The SQLite file of ``db`` if given, else of ``$GPRWARN_DB``, else :func:`default_db_path`.

    Raises
    ------
    StoreConfigError
        The store named is not an SQLite file (a server URL).
    """
    scheme, target = split_db(resolve_db(db))
    if scheme != "sqlite":
        raise StoreConfigError(f"{store_name(db)}: not an SQLite store")
    return Path(target)


def open_store(
    db: str | os.PathLike[str] | None = None, *, create: bool = True, read_only: bool = False
) -> Store:
    """Open the store named ``db`` (resolved by :func:`resolve_db`).

    Parameters
    ----------
    db
        A path (an SQLite file), ``sqlite:///path`` or a PostgreSQL URL.
    create
        Create the store when missing (``ingest``). SQLite: only the default
        location's directory is created: an explicit ``--db`` or
        ``$GPRWARN_DB`` whose directory does not exist is a
        :class:`StoreError` ("no such directory"), so a typo does not grow a
        new tree and an empty store. PostgreSQL: the schema is created in an
        existing database (the database itself is the administrator's).
        False: a missing store is a :class:`StoreError` ("no such store").
    read_only
        Open for reading only (``status``, ``history``, ``report``): never
        creates anything, a missing store is "no such store" (SQLite), and a
        store in a directory this process cannot write can still be read.

    Raises
    ------
    StoreConfigError
        The name is a URL of an unknown scheme, or its backend's driver is
        not installed.
    StoreError
        The store cannot be opened; the message names it (a URL without its
        password).
    """
    scheme, target = split_db(resolve_db(db))
    module, name = BACKENDS[scheme].split(":")
    backend = getattr(importlib.import_module(module), name)
    if scheme == "sqlite":
        path = Path(target)
        store: Store = backend(
            path,
            create=create and not read_only,
            read_only=read_only,
            make_dirs=create and not read_only and path == default_db_path(),
        )
    else:
        store = backend(target, create=create and not read_only, read_only=read_only)
    return store
