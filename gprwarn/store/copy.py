"""Copy every site, epoch and file record from one store to another, either backend.

What ``gprwarn copy-store`` does: to move a team from an SQLite file to a
PostgreSQL database, to take a server store home as a file, or to merge two
stores of different sites. The copy goes through the :class:`Store` interface
alone, so any backend pair works and the records arrive as the source holds
them (levels and findings included: nothing is recomputed).

On the target everything happens in one write transaction that takes the
whole store (PostgreSQL: the store-wide lock, exclusively; ingest writers wait
for it): the copy is there whole or not at all. Before it commits, the copy
reads back from the target what it wrote, site by site, and compares it with
what it read from the source; the counts it returns are those it read back.
Rows' bookkeeping times (when a site, an epoch or a file came in) are the
copy's own: the interface does not carry them, and nothing reads them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from gprwarn.exceptions import StoreError
from gprwarn.store.base import FileRecord, SiteRecord, Store
from gprwarn.store.rows import to_json

#: How many site ids a refusal names before it says "and N more".
NAMED_SITES = 5


@dataclass(frozen=True)
class CopyCounts:
    """What a copy put in the target, as read back from it before the commit."""

    sites: int
    epochs: int
    files: int
    replaced: int = 0


class StoreCopyError(StoreError):
    """A copy was refused (the target holds some of the sites) or failed its check."""


def _site_key(site: SiteRecord) -> tuple[str, int, bytes, str, str]:
    # JSON text, not the dicts: a NaN in a reference is equal to itself only as text.
    return (
        site.site_id,
        int(site.reference_ns),
        site.region_ids.tobytes(),
        to_json(site.reference),
        to_json(site.settings),
    )


def _names(site_ids: list[str]) -> str:
    shown = ", ".join(repr(s) for s in site_ids[:NAMED_SITES])
    more = len(site_ids) - NAMED_SITES
    return shown + (f" and {more} more" if more > 0 else "")


def copy_store(
    source: Store,
    target: Store,
    *,
    replace: bool = False,
    target_name: str = "the target",
    on_site: Callable[[str], None] | None = None,
) -> CopyCounts:
    """Copy every site of ``source``, its epochs and its files' records, into ``target``.

    Parameters
    ----------
    source
        The store to read (it is only read).
    target
        The store to write, opened for writing.
    replace
        Replace the sites the target already holds (their epochs and file
        records go first); without it such a target is refused and nothing
        is written. The target's other sites are kept either way.
    target_name
        How messages name the target (a path, or a URL without its password).
    on_site
        Called with each site id once it is written (progress reporting).

    Returns
    -------
    CopyCounts
        Sites, epochs and file records read back from the target, and how many
        of the sites replaced ones it held.

    Raises
    ------
    StoreCopyError
        The target holds some of the sites and ``replace`` is False, or what
        was read back differs from what was read from the source; the
        target's transaction rolled back, so it is as it was.
    StoreError
        Either store cannot be used; the target is as it was.
    """
    site_ids = source.site_ids()
    with target.transaction():
        held = [s for s in site_ids if target.get_site(s) is not None]
        if held and not replace:
            raise StoreCopyError(
                f"{target_name}: already holds {len(held)} of the {len(site_ids)} sites to "
                f"copy ({_names(held)}); nothing copied (--replace replaces them)"
            )
        for site_id in held:
            target.delete_site(site_id)
        written: dict[str, tuple[SiteRecord, dict[int, tuple[str, str]], list[FileRecord]]] = {}
        for site_id in site_ids:
            site = source.get_site(site_id)
            if site is None:  # forgotten on the source since it was listed
                continue
            epochs = source.epochs(site_id)
            files = source.files(site_id)
            target.put_site(site)
            target.put_epochs(epochs)
            target.record_files(files)
            written[site_id] = (site, {e.time_ns: (e.digest, e.source) for e in epochs}, files)
            if on_site is not None:
                on_site(site_id)
        return _verify(target, written, len(held), target_name)


def _verify(
    target: Store,
    written: dict[str, tuple[SiteRecord, dict[int, tuple[str, str]], list[FileRecord]]],
    replaced: int,
    target_name: str,
) -> CopyCounts:
    """Read back from ``target`` (inside the copy's transaction) what was written; the counts."""
    epochs = files = 0
    for site_id, (site, digests, file_records) in written.items():
        problem = ""
        got = target.get_site(site_id)
        stored = [s.time_ns for s in target.summaries(site_id)]
        if got is None or _site_key(got) != _site_key(site):
            problem = "its site record differs"
        elif stored != sorted(digests):
            problem = f"{len(stored)} epochs read back for {len(digests)} copied"
        elif target.epoch_digests(site_id, stored) != digests:
            problem = "an epoch's content digest or source differs"
        elif target.files(site_id) != sorted(file_records, key=lambda f: f.file_hash):
            problem = "its file records differ"
        if problem:
            raise StoreCopyError(
                f"{target_name}: site {site_id!r} read back wrong after the copy ({problem}); "
                "nothing copied"
            )
        epochs += len(stored)
        files += len(file_records)
    return CopyCounts(sites=len(written), epochs=epochs, files=files, replaced=replaced)
