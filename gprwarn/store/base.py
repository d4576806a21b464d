"""The store interface: what ingest, status, history and report need from a database.

The rest of gprwarn talks only to :class:`Store`, so a server database can take
the embedded SQLite store's place (:mod:`gprwarn.store.sqlite`) without
touching ingest or the commands. Records are plain dataclasses of numbers,
strings and numpy arrays; times are integer nanoseconds since 1970 (UTC), the
same instants as ``Survey.times``.

This module imports only the standard library (numpy only for type checking):
``gprwarn status`` goes through it on every cron run.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator, Mapping, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt


@dataclass(frozen=True, eq=False)
class SiteRecord:
    """A monitored site: its reference epoch, its region of interest and its warning settings.

    Attributes
    ----------
    site_id
        The site, as in the survey files' ``site_id``.
    reference_ns
        The reference epoch's instant (ns since 1970, UTC).
    region_ids
        Block ids of the region of interest, chosen once on the reference epoch,
        nearest the opening centre first.
    reference
        The reference state the warning rules compare against (longest H1 bar,
        H1 count, noise band...), as plain JSON-able data
        (see :meth:`gprwarn.core.Reference.to_dict`).
    settings
        The warning settings, as plain JSON-able data
        (see :meth:`gprwarn.core.WarningSettings.to_dict`).
    """

    site_id: str
    reference_ns: int
    region_ids: npt.NDArray[np.int64]
    reference: dict[str, Any]
    settings: dict[str, Any]


@dataclass(frozen=True, eq=False)
class EpochRecord:
    """One stored survey epoch of one site.

    ``region_positions`` holds the region's blocks in ``SiteRecord.region_ids``
    order, NaN where a block was not detected, so features and warnings can be
    recomputed without the survey file.
    """

    site_id: str
    time_ns: int
    digest: str
    source: str
    file_hash: str
    event: int | None
    sigma: float | None
    region_positions: npt.NDArray[np.float64]
    n_missing: int
    diagrams: list[npt.NDArray[np.float64]]
    features: dict[str, float]
    truth: dict[str, float] = field(default_factory=dict)
    level: int = 3
    findings: list[dict[str, Any]] = field(default_factory=list)
    #: The movement channel's statistics (:func:`gprwarn.site.records.movement`);
    #: empty for an epoch of a site founded before the channel.
    movement: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class EpochSummary:
    """The light part of an epoch record: what status and the rule engine read."""

    site_id: str
    time_ns: int
    event: int | None
    sigma: float | None
    n_missing: int
    n_region: int
    features: dict[str, float]
    level: int
    findings: list[dict[str, Any]]
    source: str
    movement: dict[str, float] = field(default_factory=dict)
    #: The site's forecast, on its latest epoch only (:mod:`gprwarn.site.forecast`);
    #: empty on every other epoch.
    forecast: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class FileRecord:
    """An ingested file as the store remembers it: by content hash, for its site."""

    file_hash: str
    path: str
    site_id: str
    n_epochs: int


@dataclass(frozen=True)
class Assessment:
    """The warning level of one epoch and the findings that raised it, as stored."""

    time_ns: int
    level: int
    findings: list[dict[str, Any]]


#: The fields of a reference (``gprwarn.core.state.Reference``) that hold per-block
#: arrays: all but a few hundred bytes of its JSON, and nothing status reads.
REFERENCE_ARRAYS = ("region_positions", "anchor_ids", "anchor_positions", "reference_blocks")


def reference_head(reference: dict[str, Any]) -> dict[str, Any]:
    """A reference without its per-block arrays (:data:`REFERENCE_ARRAYS`).

    What ``status`` reads of every site: decoding a thousand sites' whole
    references (5 kB of JSON each) was a fifth of its time.
    """
    return {k: v for k, v in reference.items() if k not in REFERENCE_ARRAYS}


class Store(ABC):
    """Where gprwarn keeps its sites and epochs.

    Every write happens inside :meth:`transaction`, which must take the write
    lock at its start (so concurrent writers queue rather than fail) and must
    commit everything or nothing.
    """

    @abstractmethod
    def transaction(
        self, site_id: str | Sequence[str] | None = None
    ) -> AbstractContextManager[None]:
        """A write transaction: all writes inside it are stored whole or not at all.

        Parameters
        ----------
        site_id
            The site (or sites) the transaction writes. A backend may then lock
            only those sites, so that writers of different sites do not wait
            for each other (PostgreSQL); None locks the whole store. The SQLite
            store ignores it: one lock for the file.
        """

    @abstractmethod
    def site_ids(self) -> list[str]:
        """Every site in the store, sorted."""

    @abstractmethod
    def get_site(self, site_id: str) -> SiteRecord | None:
        """The site, or None when it is not in the store."""

    @abstractmethod
    def get_reference(self, site_id: str) -> tuple[dict[str, Any], dict[str, Any]] | None:
        """A site's ``(reference, settings)`` without its region (what status needs), or None."""

    def references(
        self, site_ids: Sequence[str]
    ) -> dict[str, tuple[dict[str, Any], dict[str, Any]]]:
        """What ``status`` reads of many sites: site -> ``(reference head, settings)``.

        The reference without its per-block arrays
        (:func:`reference_head`), of the sites stored. This
        default asks :meth:`get_reference` one site at a time; the backends read
        the stored heads in one query.
        """
        out = {}
        for site_id in site_ids:
            got = self.get_reference(site_id)
            if got is not None:
                out[site_id] = (reference_head(got[0]), got[1])
        return out

    @abstractmethod
    def put_site(self, site: SiteRecord) -> None:
        """Create a site (inside a transaction); an existing site is an error."""

    @abstractmethod
    def epoch_digests(self, site_id: str, times_ns: Sequence[int]) -> dict[int, tuple[str, str]]:
        """For those of ``times_ns`` already stored: time -> (digest, source)."""

    @abstractmethod
    def put_epochs(self, records: Sequence[EpochRecord], *, replace: bool = False) -> None:
        """Store epochs (inside a transaction); ``replace`` overwrites stored ones."""

    @abstractmethod
    def summaries(
        self,
        site_id: str,
        *,
        since_ns: int | None = None,
        lookback: int = 0,
    ) -> list[EpochSummary]:
        """A site's epochs in time order, light part only.

        With ``since_ns``: the epochs at or after it, preceded by the ``lookback``
        epochs just before it (what a rule looking back needs).
        """

    def epoch_event(self, site_id: str, time_ns: int) -> int | None:
        """The ``event`` of a stored epoch; None when it has none or is not stored.

        What ``status`` needs to say whether a site was founded on event 0. This
        default reads the site's epochs from ``time_ns`` on; a backend should
        answer it with one lookup.
        """
        for summary in self.summaries(site_id, since_ns=time_ns):
            if summary.time_ns == time_ns:
                return None if summary.event is None else int(summary.event)
        return None

    def epoch_events(self, times_ns: Mapping[str, int]) -> dict[str, int | None]:
        """:meth:`epoch_event` of one epoch per site: site -> the event at ``times_ns[site]``.

        Every site of ``times_ns`` is a key (None: no event, or no such epoch).
        This default asks one epoch at a time; a server backend should answer in
        one query.
        """
        return {site_id: self.epoch_event(site_id, t) for site_id, t in times_ns.items()}

    @abstractmethod
    def epochs(self, site_id: str) -> list[EpochRecord]:
        """A site's epochs in time order, in full (positions and diagrams)."""

    @abstractmethod
    def set_assessments(self, site_id: str, assessments: Sequence[Assessment]) -> None:
        """Store the warning level of epochs (inside a transaction)."""

    @abstractmethod
    def set_forecast(self, site_id: str, time_ns: int, forecast: dict[str, Any]) -> None:
        """Store ``forecast`` with one epoch and clear every other epoch's (inside a transaction).

        A site's forecast is made at its latest epoch; keeping one elsewhere
        could only ever be read as current by mistake.
        """

    @abstractmethod
    def delete_site(self, site_id: str) -> int:
        """Remove a site, its epochs and its files' records (inside a transaction).

        Returns how many epochs went; 0 and nothing removed for an unknown site.
        """

    @abstractmethod
    def file_known(self, file_hash: str) -> bool:
        """True when a file with this content hash was ingested whole."""

    @abstractmethod
    def record_file(self, file_hash: str, path: str, site_id: str, n_epochs: int) -> None:
        """Remember an ingested file by content hash (inside a transaction)."""

    def record_files(self, files: Sequence[FileRecord]) -> None:
        """:meth:`record_file` of many files (inside a transaction).

        What ``copy-store`` writes. This default records one at a time; a server
        backend should send them together.
        """
        for f in files:
            self.record_file(f.file_hash, f.path, f.site_id, f.n_epochs)

    @abstractmethod
    def files(self, site_id: str) -> list[FileRecord]:
        """The ingested files of a site, sorted by content hash."""

    @abstractmethod
    def latest(self, site_ids: Sequence[str] | None = None) -> list[EpochSummary]:
        """The latest epoch of each site (all sites when None), sorted by site."""

    @abstractmethod
    def close(self) -> None:
        """Release the connection."""

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def iter_sites(self) -> Iterator[SiteRecord]:
        for site_id in self.site_ids():
            site = self.get_site(site_id)
            if site is not None:
                yield site
