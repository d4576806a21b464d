"""Ingest survey files into the store: files, transactions and processes.

A file is read and checked (:mod:`gprwarn.survey`), its site's records are
computed (:mod:`gprwarn.site.records`), and they are stored and assessed
(:mod:`gprwarn.site.assess`) in one transaction.

One file is one write transaction: it is stored whole or not at all. The heavy
work (reading the netCDF file, barcodes, features) happens before the
transaction opens, so concurrent ingests hold the write lock only for the few
milliseconds of the inserts and the re-evaluation of the warnings.

Idempotence: a file whose bytes were ingested before is recognised by its
sha256 and skipped without being read; an epoch already stored with the same
content (``Survey.epoch_digest``) is skipped; the same epoch with different
content makes the whole file refused unless ``replace``. Epochs may arrive out
of order: after every file the warnings of the site are re-evaluated in time
order from the earliest epoch the file added.
"""

from __future__ import annotations

import dataclasses
import glob
import hashlib
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gprwarn.core import WarningSettings
from gprwarn.exceptions import PlainFileError, SurveyError
from gprwarn.site.assess import reevaluate
from gprwarn.site.records import epoch_record, new_site
from gprwarn.site.status import FOUNDED_WITHOUT_EVENT_0
from gprwarn.store import EpochRecord, SiteRecord, Store, open_store, resolve_db_path
from gprwarn.survey import read_survey

#: What ``ingest`` did with one file.
STORED, UNCHANGED, REJECTED = "stored", "unchanged", "rejected"
#: Only inside a parallel batch: put off until the site's reference epoch is in.
DEFERRED = "deferred"


@dataclass(frozen=True)
class FileResult:
    """The outcome of ingesting one file.

    ``status`` is ``"stored"`` (at least one epoch written, or all epochs were
    already there), ``"unchanged"`` (the same bytes were ingested before) or
    ``"rejected"`` (nothing of the file was stored; ``message`` says why,
    naming the file, the field and the rule).
    """

    path: str
    status: str
    site_id: str | None = None
    stored: int = 0
    skipped: int = 0
    replaced: int = 0
    message: str = ""

    def line(self) -> str:
        """One line for a person or a log."""
        if self.status == REJECTED:
            return f"REJECTED {self.message}"
        if self.status == UNCHANGED:
            return f"unchanged {self.path}: {self.message}"
        parts = [f"{self.stored} epoch{'s' * (self.stored != 1)} stored"]
        if self.replaced:
            parts.append(f"{self.replaced} replaced")
        if self.skipped:
            parts.append(f"{self.skipped} already stored, skipped")
        return f"stored {self.path}: site {self.site_id}: {', '.join(parts)}"


class _Rejected(Exception):
    def __init__(self, message: str):
        super().__init__(message)
        self.message = message


class _SiteChanged(Exception):
    """Another process created the site with another region while we computed."""


# ---------------------------------------------------------------- paths


def expand_paths(paths: Iterable[str | os.PathLike[str]]) -> list[str]:
    """Files, directories (every ``*.nc`` below, sorted) and globs, in order, once each.

    A pattern that matches nothing and a path that does not exist are kept, so
    that ingesting them reports the problem by name.
    """
    out: list[str] = []
    seen: set[str] = set()

    def add(path: str) -> None:
        key = os.path.abspath(path)
        if key not in seen:
            seen.add(key)
            out.append(path)

    for raw in paths:
        path = os.fspath(raw)
        if os.path.isdir(path):
            for nc in sorted(Path(path).rglob("*.nc")):
                if nc.is_file() and not nc.name.startswith("."):
                    add(str(nc))
        elif not os.path.exists(path) and glob.has_magic(path):
            matches = sorted(glob.glob(path, recursive=True))
            for found in matches or [path]:
                for file in expand_paths([found]) if os.path.isdir(found) else [found]:
                    add(file)
        else:
            add(path)
    return out


def file_hash(path: str | os.PathLike[str]) -> str:
    """sha256 of the file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# ---------------------------------------------------------------- one file


def ingest_file(
    store: Store,
    path: str | os.PathLike[str],
    *,
    replace: bool = False,
    settings: WarningSettings | None = None,
    defer_new_site: bool = False,
    found_without_event_0: bool = False,
) -> FileResult:
    """Ingest one survey file in one transaction; never raises for a bad file.

    Parameters
    ----------
    store
        Where to store it.
    replace
        Overwrite stored epochs whose content differs (otherwise the file is refused).
    settings
        Warning settings for a site this file creates; an existing site keeps its own.
    defer_new_site
        Do not create a site from a file without an ``event = 0`` epoch; return
        ``"deferred"`` instead. A parallel batch uses it so that the site's
        reference is its event-0 epoch whichever worker finishes first.
    found_without_event_0
        Let a file whose ``event`` variable has no 0 found a new site on its
        earliest epoch (a survey that truly has no natural-state epoch).
        Without it such a file is rejected while its site does not exist, so
        that whichever process gets there first, a site is only ever founded on
        its event 0 (:func:`_founding_settings`).
    """
    name = os.fspath(path)
    settings = settings or WarningSettings()
    try:
        content_hash = file_hash(name)
    except FileNotFoundError:
        return FileResult(name, REJECTED, message=f"{name}: (file): file does not exist")
    except OSError as exc:
        return FileResult(name, REJECTED, message=f"{name}: (file): cannot read: {exc}")
    if not replace and store.file_known(content_hash):
        return FileResult(name, UNCHANGED, message="same content as an ingested file, skipped")
    try:
        survey = read_survey(name)
    except SurveyError as exc:
        return FileResult(name, REJECTED, message="; ".join(str(v) for v in exc.violations))

    if (
        defer_new_site
        and (survey.events is None or not (survey.events == 0).any())
        and store.get_site(survey.site_id) is None
    ):
        return FileResult(name, DEFERRED, site_id=survey.site_id, message="waiting for the site")
    digests = [survey.epoch_digest(i) for i in range(survey.n_epochs)]
    times = [int(t) for t in survey.times.astype("datetime64[ns]").astype(np.int64)]
    try:
        for _attempt in range(5):
            site = store.get_site(survey.site_id)
            if site is None:
                site = new_site(
                    survey, _founding_settings(survey, settings, name, found_without_event_0)
                )
            else:
                _refuse_an_older_baseline(survey, site, times, name)
            todo = _plan(store, survey, site, times, digests, name, replace)
            records = [epoch_record(survey, i, site, digests[i], name, content_hash) for i in todo]
            try:
                return _commit(
                    store,
                    survey,
                    site,
                    records,
                    times,
                    digests,
                    name,
                    content_hash,
                    replace,
                )
            except _SiteChanged:
                continue
        raise _Rejected(f"{name}: site_id: site {survey.site_id!r} kept changing; try again")
    except _Rejected as exc:
        return FileResult(name, REJECTED, site_id=survey.site_id, message=exc.message)
    except PlainFileError as exc:
        # The site's own learned model (a per-site setting) cannot be loaded: the
        # transaction rolled back, so nothing of this file is stored, and the batch
        # goes on with the other sites' files.
        message = (
            f"{name}: site {survey.site_id!r}: its warning model {exc}; nothing stored "
            "(restore the model file the site names)"
        )
        return FileResult(name, REJECTED, site_id=survey.site_id, message=message)


def _founding_settings(
    survey: Any, settings: WarningSettings, name: str, found_without_event_0: bool
) -> WarningSettings:
    """The settings a site founded by this file gets; refuses to found it on a later state.

    Two processes founding one site used to race: the one with the site's later
    files could found it on event 3 before the other stored event 0, and the
    natural state was then refused. The region and band cannot be chosen again
    from the store (it keeps only the region's blocks), so rather than repair a
    wrong reference this makes one impossible: only a file with an event-0
    epoch founds a site. The other file stores nothing and the next run, after
    the event-0 file, takes it. A file without an ``event`` variable names no
    natural state and founds on its earliest epoch, as the format says.
    """
    if survey.events is None or bool((survey.events == 0).any()):
        return settings
    if not found_without_event_0:
        raise _Rejected(
            f"{name}: event: site {survey.site_id!r} has no reference yet and this file "
            "has no event-0 epoch to found it on: ingest its event-0 file first "
            "(nothing stored; a later run takes this file), or pass "
            "--found-without-event-0 if the survey has no event 0"
        )
    # Remembered with the site, so that status says it was asked for.
    return dataclasses.replace(settings, extra={**settings.extra, FOUNDED_WITHOUT_EVENT_0: True})


def _plan(
    store: Store,
    survey: Any,
    site: SiteRecord,
    times: Sequence[int],
    digests: Sequence[str],
    name: str,
    replace: bool,
) -> list[int]:
    """Indices of the file's epochs to compute and store; refuses a conflicting file."""
    stored = store.epoch_digests(site.site_id, times)
    todo = []
    for i, (t, digest) in enumerate(zip(times, digests, strict=True)):
        if t in stored and stored[t][0] == digest:
            continue
        if t in stored and not replace:
            raise _Rejected(_conflict(name, survey, i, stored[t][1]))
        todo.append(i)
    return todo


def _refuse_an_older_baseline(
    survey: Any, site: SiteRecord, times: Sequence[int], name: str
) -> None:
    """Refuse an event-0 epoch older than the epoch its site was founded on.

    A site whose first file had no event 0 was founded on that file's earliest
    epoch; its natural state arriving later would be measured from a blasted
    one (blast20's natural state showed a -27 % drop against blast 10). The
    region and band cannot be chosen again from the store (it keeps only the
    region's blocks), so the way out is to forget the site and ingest again.
    """
    if survey.events is None:
        return
    older = [i for i, t in enumerate(times) if survey.events[i] == 0 and t < site.reference_ns]
    if not older:
        return
    when = np.datetime_as_string(survey.times[older[0]], unit="s")
    founded = np.datetime_as_string(np.datetime64(int(site.reference_ns), "ns"), unit="s")
    raise _Rejected(
        f"{name}: event: epoch {when}Z of site {survey.site_id!r} is event 0 (the natural "
        f"state) but older than {founded}Z, the epoch the site was founded on; its levels "
        f"would be measured from the wrong state. Run 'gprwarn forget {survey.site_id}' "
        "and ingest the site's files again"
    )


def _conflict(name: str, survey: Any, index: int, other: str) -> str:
    when = np.datetime_as_string(survey.times[index], unit="s")
    return (
        f"{name}: x/y: epoch {when}Z of site {survey.site_id!r} is already stored with "
        f"different content (from {other}); use --replace to replace it"
    )


def _commit(
    store: Store,
    survey: Any,
    site: SiteRecord,
    records: list[EpochRecord],
    times: Sequence[int],
    digests: Sequence[str],
    name: str,
    content_hash: str,
    replace: bool,
) -> FileResult:
    with store.transaction():
        current = store.get_site(site.site_id)
        if current is None:
            store.put_site(site)
        elif not np.array_equal(current.region_ids, site.region_ids) or (
            current.reference != site.reference
        ):
            # Another process created the site while we computed, on another reference:
            # our features belong to a region the site does not have. Compute again.
            raise _SiteChanged
        # Under the write lock, look again: another process may have stored some epochs.
        stored = store.epoch_digests(site.site_id, [r.time_ns for r in records])
        fresh, replaced = [], 0
        for r in records:
            if r.time_ns in stored:
                if stored[r.time_ns][0] == r.digest:
                    continue
                if not replace:
                    index = times.index(r.time_ns)
                    raise _Rejected(_conflict(name, survey, index, stored[r.time_ns][1]))
                replaced += 1
            fresh.append(r)
        if fresh:
            store.put_epochs(fresh, replace=replace)
            reevaluate(store, site, since_ns=min(r.time_ns for r in fresh))
        store.record_file(content_hash, name, site.site_id, len(times))
    return FileResult(
        name,
        STORED,
        site_id=site.site_id,
        stored=len(fresh) - replaced,
        replaced=replaced,
        skipped=len(times) - len(fresh),
    )


# ---------------------------------------------------------------- a batch

_PRELOAD = ("gprwarn.site.ingest", "gprwarn.survey", "gprwarn.topology", "xarray", "netCDF4")
_BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
_WORKER_STORE: Store | None = None
_WORKER_OPTIONS: dict[str, Any] = {}


def _worker_init(db: str, replace: bool, settings: dict[str, Any]) -> None:
    global _WORKER_STORE
    _WORKER_STORE = open_store(db)
    _WORKER_OPTIONS.update(replace=replace, settings=WarningSettings.from_dict(settings))


def _worker_ingest(path: str, defer_new_site: bool, found: bool = False) -> FileResult:
    assert _WORKER_STORE is not None
    return ingest_file(
        _WORKER_STORE,
        path,
        defer_new_site=defer_new_site,
        found_without_event_0=found,
        **_WORKER_OPTIONS,
    )


def ingest_paths(
    db: str | os.PathLike[str] | None,
    paths: Iterable[str | os.PathLike[str]],
    *,
    replace: bool = False,
    jobs: int = 1,
    settings: WarningSettings | None = None,
    on_result: Callable[[FileResult], None] | None = None,
    found_without_event_0: bool = False,
) -> list[FileResult]:
    """Ingest files, directories and globs into the store at ``db``.

    Parameters
    ----------
    db
        The store (resolved by :func:`gprwarn.store.resolve_db_path`).
    jobs
        Worker processes. netCDF/HDF5 is not thread-safe, so files are spread
        over processes, each with its own store connection; SQLite's write
        lock serialises their short transactions.
    on_result
        Called with each file's result as it completes (progress reporting).
    found_without_event_0
        Let a file without an event-0 epoch found a new site (see
        :func:`ingest_file`); it is still tried last, after the batch's others.

    Returns
    -------
    list of FileResult
        In the order the files completed.
    """
    files = expand_paths(paths)
    settings = settings or WarningSettings()
    results: list[FileResult] = []

    def done(result: FileResult) -> None:
        results.append(result)
        if on_result is not None:
            on_result(result)

    db_path = str(resolve_db_path(db))
    if jobs <= 1 or len(files) <= 1:
        with open_store(db_path) as store:
            # The same two passes as in parallel: a file that would found a site on
            # an epoch other than its event 0 waits for the rest of the batch, so
            # the site's reference does not depend on the order of the paths.
            deferred = []
            for path in files:
                result = ingest_file(
                    store, path, replace=replace, settings=settings, defer_new_site=True
                )
                if result.status == DEFERRED:
                    deferred.append(path)
                else:
                    done(result)
            for path in deferred:
                done(
                    ingest_file(
                        store,
                        path,
                        replace=replace,
                        settings=settings,
                        found_without_event_0=found_without_event_0,
                    )
                )
        return results

    import multiprocessing

    # Create the store (and run migrations) once, before the workers race to.
    open_store(db_path).close()
    # forkserver: workers start from a clean interpreter, never from a copy of a
    # parent that may hold HDF5 state or an SQLite connection.
    context = multiprocessing.get_context("forkserver")
    # The server imports the heavy modules once; each worker forks from it
    # with them loaded instead of importing them again. The server holds no
    # file or connection, so nothing but code is shared. (Ignored if this
    # process's forkserver is already running.)
    context.set_forkserver_preload(list(_PRELOAD))
    # One BLAS thread per worker: the matrices of a 42-block region are tiny, and
    # OpenBLAS threads that spin-wait between calls steal the cores the other
    # workers need. Workers inherit the environment when they start.
    saved = {k: os.environ.get(k) for k in _BLAS_THREADS}
    for key in _BLAS_THREADS:
        os.environ.setdefault(key, "1")
    try:
        _parallel(context, jobs, db_path, replace, settings, files, done, found_without_event_0)
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    return results


def _parallel(
    context: Any,
    jobs: int,
    db_path: str,
    replace: bool,
    settings: WarningSettings,
    files: list[str],
    done: Callable[[FileResult], None],
    found_without_event_0: bool = False,
) -> None:
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(
        max_workers=jobs,
        mp_context=context,
        initializer=_worker_init,
        initargs=(db_path, replace, settings.to_dict()),
    ) as pool:
        # Two passes: a file that would found a site on an epoch other than its
        # event 0 waits until every other file is in, so the reference does not
        # depend on which worker happens to finish first.
        deferred = []
        futures = [pool.submit(_worker_ingest, path, True) for path in _interleave(files)]
        for future in as_completed(futures):
            result = future.result()
            if result.status == DEFERRED:
                deferred.append(result)
            else:
                done(result)
        for wave in _founders_first(deferred, files):
            futures = [
                pool.submit(_worker_ingest, path, False, found_without_event_0) for path in wave
            ]
            for future in as_completed(futures):
                done(future.result())


def _founders_first(deferred: Sequence[FileResult], files: Sequence[str]) -> list[list[str]]:
    """The deferred files in two waves: each site's first listed file, then the others.

    A deferred file whose site is still missing may found it (a file without an
    ``event`` variable, or with ``--found-without-event-0``). Sent together, the
    site's files would race to found it on any of their epochs; sent first, its
    first listed file founds it, as with ``--jobs 1``.
    """
    rank = {path: i for i, path in enumerate(files)}
    ordered = sorted((r.path for r in deferred), key=rank.__getitem__)
    site_of = {r.path: r.site_id for r in deferred}
    founders: dict[str | None, str] = {}
    for path in ordered:
        founders.setdefault(site_of[path], path)
    first = set(founders.values())
    return [list(founders.values()), [path for path in ordered if path not in first]]


def _interleave(files: Sequence[str]) -> list[str]:
    """The files round-robin over their directories, each directory's order kept.

    Survey files of one site usually share a directory. Taking one file of each
    directory in turn puts every site's first file (its event 0, when sorted)
    into the first tasks, and a site's later files behind other sites' work,
    so fewer of them arrive before their site exists and are deferred.
    """
    by_dir: dict[str, list[str]] = {}
    for path in files:
        by_dir.setdefault(os.path.dirname(os.path.abspath(path)), []).append(path)
    queues = list(by_dir.values())
    out: list[str] = []
    for rank in range(max((len(q) for q in queues), default=0)):
        out.extend(q[rank] for q in queues if rank < len(q))
    return out
