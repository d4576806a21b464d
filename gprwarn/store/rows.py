"""Site and epoch rows as both backends store them: column lists, encoding and decoding.

The SQLite and PostgreSQL stores keep the same columns in the same order
(their schemas are one design, their migrations one list each), so one
module turns records into row values and rows back into records: arrays as
little-endian float64 bytes, JSON as Python's own text (NaN and Infinity
kept, which strict JSON and PostgreSQL's jsonb would refuse).

numpy is imported inside the functions that decode arrays: status reads only
JSON and numbers, and skipping numpy's import is a third of its start-up.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from gprwarn.store.base import EpochRecord, EpochSummary, SiteRecord, reference_head

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

#: The schema version whose migration adds ``sites.reference_head``.
REFERENCE_HEAD_VERSION = 4


def reference_head_updates(rows: Sequence[Sequence[Any]]) -> list[tuple[str, str]]:
    """``(reference_head JSON, site_id)`` for rows of ``(site_id, reference JSON)``."""
    return [(to_json(reference_head(json.loads(r[1]))), r[0]) for r in rows]


#: What :func:`site_from_row` reads.
SITE_COLUMNS = "site_id, reference_ns, region_ids, reference, settings"
#: What status and the rule engine read of an epoch (:func:`summary_from_row`).
SUMMARY_COLUMNS = (
    "site_id, time_ns, event, sigma, n_missing, n_region, features, level, findings, source, "
    "movement, forecast"
)
#: Every column of the epochs table, in the table's order (:func:`epoch_values`).
EPOCH_COLUMNS = (
    "site_id, time_ns, digest, source, file_hash, event, sigma, dims, n_region, n_missing, "
    "positions, h0, h1, features, truth, level, findings, ingested_at, movement, forecast"
)
#: What :func:`record_from_row` reads.
RECORD_COLUMNS = (
    "site_id, time_ns, digest, source, file_hash, event, sigma, dims, n_missing, "
    "positions, h0, h1, features, truth, level, findings, movement"
)


def to_json(value: Any) -> str:
    """Compact JSON; NaN and Infinity kept (features may be NaN by definition)."""
    return json.dumps(value, separators=(",", ":"), allow_nan=True)


def blob(values: npt.ArrayLike) -> bytes:
    """An array's little-endian float64 bytes."""
    import numpy as np

    return np.ascontiguousarray(values, dtype="<f8").tobytes()


def floats(data: bytes | memoryview, columns: int) -> npt.NDArray[np.float64]:
    """The array of ``columns`` columns that :func:`blob` stored."""
    import numpy as np

    return np.frombuffer(bytes(data), dtype="<f8").reshape(-1, columns).copy()


def _int(value: Any) -> int | None:
    return None if value is None else int(value)


def epoch_values(r: EpochRecord, ingested_at: float) -> tuple[Any, ...]:
    """The row of ``r`` in :data:`EPOCH_COLUMNS` order."""
    import numpy as np

    positions = np.asarray(r.region_positions, dtype=np.float64)
    h0, h1 = (np.asarray(d, dtype=np.float64).reshape(-1, 2) for d in r.diagrams[:2])
    return (
        r.site_id,
        int(r.time_ns),
        r.digest,
        r.source,
        r.file_hash,
        _int(r.event),
        None if r.sigma is None else float(r.sigma),
        int(positions.shape[1]),
        int(positions.shape[0]),
        int(r.n_missing),
        blob(positions),
        blob(h0),
        blob(h1),
        to_json({k: float(v) for k, v in r.features.items()}),
        to_json({k: float(v) for k, v in r.truth.items()}),
        int(r.level),
        to_json(r.findings),
        ingested_at,
        to_json({k: float(v) for k, v in r.movement.items()}),
        "{}",  # a new or replaced epoch has no forecast yet (gprwarn.site.forecast)
    )


def summary_from_row(row: Sequence[Any]) -> EpochSummary:
    """An epoch's light part from a row of :data:`SUMMARY_COLUMNS`."""
    return EpochSummary(
        site_id=row[0],
        time_ns=int(row[1]),
        event=_int(row[2]),
        sigma=row[3],
        n_missing=int(row[4]),
        n_region=int(row[5]),
        features=json.loads(row[6]),
        level=int(row[7]),
        findings=json.loads(row[8]),
        source=row[9],
        movement=json.loads(row[10]),
        forecast=json.loads(row[11]),
    )


def record_from_row(r: Sequence[Any]) -> EpochRecord:
    """An epoch in full from a row of :data:`RECORD_COLUMNS`."""
    return EpochRecord(
        site_id=r[0],
        time_ns=int(r[1]),
        digest=r[2],
        source=r[3],
        file_hash=r[4],
        event=_int(r[5]),
        sigma=r[6],
        region_positions=floats(r[9], int(r[7])),
        n_missing=int(r[8]),
        diagrams=[floats(r[10], 2), floats(r[11], 2)],
        features=json.loads(r[12]),
        truth=json.loads(r[13]),
        level=int(r[14]),
        findings=json.loads(r[15]),
        movement=json.loads(r[16]),
    )


def site_values(site: SiteRecord, created_at: float) -> tuple[Any, ...]:
    """The row of ``site`` in the sites table's order (region ids as little-endian int64)."""
    import numpy as np

    return (
        site.site_id,
        int(site.reference_ns),
        np.ascontiguousarray(site.region_ids, dtype="<i8").tobytes(),
        to_json(site.reference),
        to_json(site.settings),
        created_at,
        to_json(reference_head(site.reference)),
    )


def site_from_row(row: Sequence[Any]) -> SiteRecord:
    """A site from a row of :data:`SITE_COLUMNS`."""
    import numpy as np

    return SiteRecord(
        site_id=row[0],
        reference_ns=int(row[1]),
        region_ids=np.frombuffer(bytes(row[2]), dtype="<i8").astype(np.int64),
        reference=json.loads(row[3]),
        settings=json.loads(row[4]),
    )
