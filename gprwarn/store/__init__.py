"""Where gprwarn keeps sites and epochs: an interface and its embedded SQLite implementation."""

from gprwarn.store.base import (
    Assessment,
    EpochRecord,
    EpochSummary,
    SiteRecord,
    Store,
    StoreError,
    default_db_path,
    open_store,
    resolve_db_path,
)

__all__ = [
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
