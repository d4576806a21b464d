"""Where gprwarn keeps sites and epochs: the interface, its backends and how one is chosen.

:class:`~gprwarn.store.base.Store` is the interface the rest of gprwarn talks
to; :data:`BACKENDS` is the one registry of its implementations, each imported
only when a store of its kind is opened. Today the embedded SQLite store
(:mod:`gprwarn.store.sqlite`) is the only one.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path

from gprwarn.exceptions import StoreError
from gprwarn.store.base import (
    Assessment,
    EpochRecord,
    EpochSummary,
    SiteRecord,
    Store,
)

#: backend name -> "module:class" of its :class:`Store` implementation.
BACKENDS: dict[str, str] = {"sqlite": "gprwarn.store.sqlite:SQLiteStore"}

__all__ = [
    "BACKENDS",
    "Assessment",
    "EpochRecord",
    "EpochSummary",
    "SiteRecord",
    "Store",
    "StoreError",
    "default_db_path",
    "open_store",
    "resolve_db_path",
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


def resolve_db_path(db: str | os.PathLike[str] | None = None) -> Path:
    """``db`` if given, else ``$GPRWARN_DB``, else :func:`default_db_path`."""
    if db:
        return Path(db)
    env = os.environ.get("GPRWARN_DB")
    if env:
        return Path(env)
    return default_db_path()


def open_store(
    db: str | os.PathLike[str] | None = None, *, create: bool = True, read_only: bool = False
) -> Store:
    """Open the store at ``db`` (resolved by :func:`resolve_db_path`).

    Parameters
    ----------
    create
        Create the file when missing (``ingest``). Only the default location's
        directory is created: an explicit ``--db`` or ``$GPRWARN_DB`` whose
        directory does not exist is a :class:`StoreError` ("no such
        directory"), so a typo does not grow a new tree and an empty store.
        False: a missing file is a :class:`StoreError` ("no such store").
    read_only
        Open for reading only (``status``, ``history``, ``report``): never
        creates anything, a missing file is "no such store", and a store in a
        directory this process cannot write can still be read.

    Raises
    ------
    StoreError
        The store cannot be opened; the message names its path.
    """
    path = resolve_db_path(db)
    module, name = BACKENDS["sqlite"].split(":")
    backend = getattr(importlib.import_module(module), name)
    store: Store = backend(
        path,
        create=create and not read_only,
        read_only=read_only,
        make_dirs=create and not read_only and path == default_db_path(),
    )
    return store
