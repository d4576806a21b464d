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
import signal
import threading
import traceback
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gprwarn.core import Reference, WarningSettings
from gprwarn.exceptions import IngestInterrupted, PlainFileError, StoreError, SurveyError
from gprwarn.formatting import iso_time
from gprwarn.site.assess import reevaluate
from gprwarn.site.forecast import mark_pending, refresh_forecast, store_forecast
from gprwarn.site.lifeline import die_with_parent, forkserver_environment, hold_lifeline
from gprwarn.site.records import (
    epoch_record,
    new_site,
    reference_diagrams,
    region_positions,
    untracked_region,
)
from gprwarn.site.status import FOUNDED_WITHOUT_EVENT_0
from gprwarn.store import EpochRecord, SiteRecord, Store, open_store, resolve_db
from gprwarn.survey import read_survey

#: What ``ingest`` did with one file.
STORED, UNCHANGED, REJECTED = "stored", "unchanged", "rejected"
#: Only inside a parallel batch: put off until the site's reference epoch is in.
DEFERRED = "deferred"
#: Only from :func:`ingest_paths`: ingesting the file raised an unexpected
#: exception (a bug in gprwarn); nothing of the file was stored.
FAILED = "failed"
#: What a directory walk takes: netCDF files, whatever the case of the suffix.
SURVEY_SUFFIXES = (".nc", ".nc4")


@dataclass(frozen=True)
class FileResult:
    """The outcome of ingesting one file.

    ``status`` is ``"stored"`` (at least one epoch written, or all epochs were
    already there), ``"unchanged"`` (the same bytes were ingested before) or
    ``"rejected"`` (nothing of the file was stored; ``message`` says why,
    naming the file, the field and the rule; ``breaches`` has each breach of
    a file that breaks several rules). From :func:`ingest_paths` also
    ``"failed"``: an unexpected exception, a bug; ``detail`` holds its traceback.
    """

    path: str
    status: str
    site_id: str | None = None
    stored: int = 0
    skipped: int = 0
    replaced: int = 0
    message: str = ""
    breaches: tuple[str, ...] = ()
    detail: str = ""
    #: Why the site's forecast could not be made after the file was stored
    #: (the epochs are stored; the site shows no forecast until the next ingest).
    forecast_error: str = ""

    @property
    def changed(self) -> bool:
        """Whether the file wrote an epoch (new or replaced).

        A file is ``"stored"`` with nothing written when every epoch it holds
        was already in the store with the same content: another file, or
        another process that got there first.
        """
        return self.stored + self.replaced > 0

    def line(self) -> str:
        """What to print for a person or a log: one line, one per breach for a rejection."""
        if self.status == REJECTED:
            return "\n".join(f"REJECTED {b}" for b in self.breaches or (self.message,))
        if self.status == FAILED:
            return f"FAILED {self.message}"
        if self.status == UNCHANGED:
            return f"unchanged {self.path}: {self.message}"
        parts = [f"{self.stored} epoch{'s' * (self.stored != 1)} stored"]
        if self.replaced:
            parts.append(f"{self.replaced} replaced")
        if self.skipped:
            parts.append(f"{self.skipped} already stored, skipped")
        if self.forecast_error:
            parts.append(f"no forecast: {self.forecast_error}")
        return f"stored {self.path}: site {self.site_id}: {', '.join(parts)}"


class _Rejected(Exception):
    def __init__(self, message: str):
        super().__init__(message)
        self.message = message


class _SiteChanged(Exception):
    """Another process created the site with another region while we computed."""


# ---------------------------------------------------------------- paths


def is_survey_name(name: str) -> bool:
    """Whether a directory walk takes a file of this name (``*.nc``, ``*.nc4``, any case)."""
    return name.lower().endswith(SURVEY_SUFFIXES)


def expand_paths(
    paths: Iterable[str | os.PathLike[str]],
    *,
    on_skip: Callable[[str, str], None] | None = None,
) -> list[str]:
    """Files, directories and globs, in order, once each.

    A directory gives every survey file below it (:func:`is_survey_name`),
    sorted. Below it, hidden entries (a name starting with a dot), files and
    directories alike, are skipped, and so are other files and links to
    directories; ``on_skip(path, reason)`` is told of each. A file named
    explicitly or matched by a glob is taken whatever its name, and ingesting
    it says whether it is a survey file. A pattern that matches nothing and a
    path that does not exist are kept, so that ingesting them reports the
    problem by name.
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
            for found in _walk(path, on_skip):
                add(found)
        elif not os.path.exists(path) and glob.has_magic(path):
            matches = sorted(glob.glob(path, recursive=True))
            for found in matches or [path]:
                for file in _walk(found, on_skip) if os.path.isdir(found) else [found]:
                    add(file)
        else:
            add(path)
    return out


def _walk(top: str, on_skip: Callable[[str, str], None] | None) -> list[str]:
    """The survey files below ``top``, sorted; every other entry goes to ``on_skip``."""
    found: list[Path] = []
    skipped: list[tuple[Path, str]] = []
    for root, dirs, names in os.walk(top):
        for name in dirs:
            where = Path(root, name)
            if name.startswith("."):
                skipped.append((where, "hidden directory, not entered"))
            elif where.is_symlink():
                skipped.append((where, "link to a directory, not followed"))
        # Pruned in place: os.walk then does not descend into them.
        dirs[:] = [d for d in dirs if not d.startswith(".") and not Path(root, d).is_symlink()]
        for name in names:
            where = Path(root, name)
            if name.startswith("."):
                skipped.append((where, "hidden file"))
            elif not is_survey_name(name):
                skipped.append((where, "not a survey file (*.nc, *.nc4)"))
            elif where.is_file():
                found.append(where)
    if on_skip is not None:
        for where, reason in sorted(skipped):
            on_skip(str(where), reason)
    return [str(p) for p in sorted(found)]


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
    position_sigma: float | None = None,
    found_without_event_0: bool = False,
    forecast: bool = True,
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
    position_sigma
        Position uncertainty (m) for a file that gives none (no
        ``position_sigma`` attribute); a file's own is always used.
    found_without_event_0
        Let a file whose ``event`` variable has no 0 found a new site on its
        earliest epoch (a survey that truly has no natural-state epoch).
        Without it such a file is rejected while its site does not exist, so
        that whichever process gets there first, a site is only ever founded on
        its event 0 (:func:`_founding_settings`).
    forecast
        After the commit, compute and store the site's forecast
        (:func:`gprwarn.site.forecast.store_forecast`). False only marks it
        pending, for a caller that forecasts each site once at the end of a
        batch (:func:`ingest_paths` does).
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
        return _invalid(name, None, exc)
    if position_sigma is not None and survey.position_sigma is None:
        # Only where the file gives none: an epoch with its own sigma keeps it
        # (Survey.uncertainty), and the digest covers it as the file's would be.
        survey = dataclasses.replace(survey, position_sigma=float(position_sigma))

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
                founding = _founding_settings(survey, settings, name, found_without_event_0)
                site = new_site(survey, founding, name)
            else:
                _refuse_other_tracking(survey, site, name)
                _refuse_an_older_baseline(survey, site, times, name)
            todo = _plan(store, survey, site, times, digests, name, replace)
            diagrams = reference_diagrams(site)
            records = [
                epoch_record(survey, i, site, digests[i], name, content_hash, diagrams)
                for i in todo
            ]
            try:
                result, token = _commit(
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
            if token is None or not forecast:
                return result
            return _forecast(store, result, token)
        raise _Rejected(f"{name}: site_id: site {survey.site_id!r} kept changing; try again")
    except _Rejected as exc:
        return FileResult(name, REJECTED, site_id=survey.site_id, message=exc.message)
    except SurveyError as exc:  # a reference that cannot found a site (new_site)
        return _invalid(name, survey.site_id, exc)
    except PlainFileError as exc:
        # The site's own learned model (a per-site setting) cannot be loaded: the
        # transaction rolled back, so nothing of this file is stored, and the batch
        # goes on with the other sites' files.
        message = (
            f"{name}: site {survey.site_id!r}: its warning model {exc}; nothing stored "
            "(restore the model file the site names)"
        )
        return FileResult(name, REJECTED, site_id=survey.site_id, message=message)


def _invalid(name: str, site_id: str | None, exc: SurveyError) -> FileResult:
    lines = tuple(str(v) for v in exc.violations)
    return FileResult(name, REJECTED, site_id=site_id, message="; ".join(lines), breaches=lines)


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
            raise _Rejected(_conflict(store, site, name, survey, i, stored[t][1]))
        todo.append(i)
    return todo


def _refuse_other_tracking(survey: Any, site: SiteRecord, name: str) -> None:
    """Refuse a file whose ``block_tracking`` is not the one its site was founded with.

    A tracked site's region is a set of block ids and an untracked one's a
    choice made again in every epoch, with its own noise band and hole
    measure: an epoch of the other kind would be compared with a reference it
    was not measured like.
    """
    founded = site.reference.get("block_tracking", "tracked")
    if survey.block_tracking != founded:
        raise _Rejected(
            f"{name}: block_tracking: site {survey.site_id!r} was founded on "
            f"block_tracking = {founded!r} surveys and this file is "
            f"{survey.block_tracking!r}; a site keeps the tracking it was founded with "
            "(nothing stored)"
        )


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
    when, founded = iso_time(times[older[0]]), iso_time(site.reference_ns)
    raise _Rejected(
        f"{name}: event: epoch {when} of site {survey.site_id!r} is event 0 (the natural "
        f"state) but older than {founded}, the epoch the site was founded on; its levels "
        f"would be measured from the wrong state. Run 'gprwarn forget {survey.site_id}' "
        "and ingest the site's files again"
    )


def _conflict(
    store: Store, site: SiteRecord, name: str, survey: Any, index: int, other: str
) -> str:
    when = iso_time(int(survey.times[index].astype("datetime64[ns]").astype(np.int64)))
    changed = ", ".join(_changed_variables(store, site, survey, index))
    return (
        f"{name}: {changed}: epoch {when} of site {survey.site_id!r} is already stored with "
        f"different content (from {other}); use --replace to replace it"
    )


def _changed_variables(store: Store, site: SiteRecord, survey: Any, index: int) -> list[str]:
    """The file's variables that differ from the stored epoch, as far as the store can tell.

    The store keeps the region's positions, the epoch's uncertainty and its
    event; a difference elsewhere (a block outside the region, the block list)
    is named as such. Only a refused file pays for reading the stored epoch.
    """
    time_ns = int(survey.times[index].astype("datetime64[ns]").astype(np.int64))
    stored = next((e for e in store.epochs(site.site_id) if e.time_ns == time_ns), None)
    coords = "x/y" if survey.dims == 2 else "x/y/z"
    if stored is None:  # gone since the digests were read: say what a digest covers
        return [coords]
    changed = []
    if survey.tracked:
        positions = region_positions(survey.positions[index], survey.block_ids, site.region_ids)
    else:
        reference = Reference.from_dict(site.reference)
        positions = untracked_region(survey.positions[index], reference)[0]
    if not np.array_equal(np.asarray(stored.region_positions), positions, equal_nan=True):
        changed.append(coords)
    if stored.sigma != survey.uncertainty(index):
        own = survey.sigma is not None and bool(np.isfinite(survey.sigma[index]).any())
        changed.append("sigma" if own else "position_sigma")
    event = None if survey.events is None else int(survey.events[index])
    if stored.event != event:
        changed.append("event")
    return changed or [f"block_id/{coords} (blocks outside the site's region)"]


def _forecast(store: Store, result: FileResult, token: str) -> FileResult:
    """The site's forecast stored after the file's commit (:func:`store_forecast`).

    Outside the file's transaction: the forecaster's fit takes a few hundred
    milliseconds, which the write lock must not be held for. The file's
    epochs are stored whatever happens here; a forecast that fails leaves
    the site without one (never a stale one), and says why.
    """
    assert result.site_id is not None
    try:
        store_forecast(store, result.site_id, token)
    except StoreError:
        raise
    except Exception as exc:  # a numerical failure must not turn a stored file into a failure
        return dataclasses.replace(result, forecast_error=f"{type(exc).__name__}: {exc}")
    return result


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
) -> tuple[FileResult, str | None]:
    """Store the file's new epochs and assess them; also the forecast token, if any changed."""
    # The site's lock: on a server store, writers of other sites go on meanwhile.
    with store.transaction(site.site_id):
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
                    other = stored[r.time_ns][1]
                    raise _Rejected(_conflict(store, site, name, survey, index, other))
                replaced += 1
            fresh.append(r)
        token = None
        if fresh:
            store.put_epochs(fresh, replace=replace)
            reevaluate(store, site, since_ns=min(r.time_ns for r in fresh))
            # The history changed: no forecast made before it may be shown as current.
            token = mark_pending(store, site.site_id)
        store.record_file(content_hash, name, site.site_id, len(times))
    result = FileResult(
        name,
        STORED,
        site_id=site.site_id,
        stored=len(fresh) - replaced,
        replaced=replaced,
        skipped=len(times) - len(fresh),
    )
    return result, token


# ---------------------------------------------------------------- a batch

# lifeline first: the fork server arms its death signal before the long imports.
_PRELOAD = (
    "gprwarn.site.lifeline",
    "gprwarn.site.ingest",
    "gprwarn.survey",
    "gprwarn.topology",
    "xarray",
    "netCDF4",
)
_BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
#: How often the parent of a parallel batch looks whether Ctrl-C was pressed.
_POLL_S = 0.1
_WORKER_STORE: Store | None = None
_WORKER_OPTIONS: dict[str, Any] = {}


def _ingest_or_fail(store: Store, path: str, **options: Any) -> FileResult:
    """:func:`ingest_file`, an unexpected exception turned into a ``"failed"`` result.

    A bug met on one file must not halt the batch (a cron job would stop at
    that file on every run); its transaction rolled back, so nothing of it is
    stored. A :class:`StoreError` is not caught: a store that cannot be used
    stops the batch.
    """
    try:
        return ingest_file(store, path, **options)
    except StoreError:
        raise
    except Exception as exc:
        message = (
            f"{path}: internal error (a bug in gprwarn): {type(exc).__name__}: {exc}; "
            "nothing of this file was stored"
        )
        return FileResult(path, FAILED, message=message, detail=traceback.format_exc())


def _worker_init(db: str, options: dict[str, Any], lifeline: Any) -> None:
    global _WORKER_STORE
    # Ctrl-C at a terminal reaches the whole process group; the parent decides
    # what happens to the files in flight (finish them, or abort on a second one).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent()  # the fork server, which itself dies with the ingesting process
    hold_lifeline(lifeline)  # and, portably, exit when the ingesting process is gone
    _WORKER_STORE = open_store(db)
    _WORKER_OPTIONS.update(options, settings=WarningSettings.from_dict(options["settings"]))


def _worker_ingest(path: str, defer_new_site: bool, found: bool = False) -> FileResult:
    assert _WORKER_STORE is not None
    return _ingest_or_fail(_WORKER_STORE, path, defer_new_site=defer_new_site, **_WORKER_OPTIONS)


@contextmanager
def _first_interrupt_stops() -> Iterator[threading.Event]:
    """The first Ctrl-C (SIGINT) sets the event; the second raises KeyboardInterrupt.

    A batch stops taking new files when the event is set and lets the files
    in flight finish, so that it can report exactly what it stored. Only in
    the main thread, with Python's own SIGINT handler in place: elsewhere a
    handler cannot be set, or the program has its own, and Ctrl-C raises
    KeyboardInterrupt as usual.
    """
    stop = threading.Event()
    if (
        threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGINT) is not signal.default_int_handler
    ):
        yield stop
        return

    def first(signum: int, frame: Any) -> None:
        stop.set()
        signal.signal(signal.SIGINT, signal.default_int_handler)

    signal.signal(signal.SIGINT, first)
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def ingest_paths(
    db: str | os.PathLike[str] | None,
    paths: Iterable[str | os.PathLike[str]],
    *,
    replace: bool = False,
    jobs: int = 1,
    settings: WarningSettings | None = None,
    on_result: Callable[[FileResult], None] | None = None,
    position_sigma: float | None = None,
    found_without_event_0: bool = False,
    on_forecast_error: Callable[[str, str], None] | None = None,
    forecast: bool = True,
) -> list[FileResult]:
    """Ingest files, directories and globs into the store at ``db``.

    Parameters
    ----------
    db
        The store (resolved by :func:`gprwarn.store.resolve_db`).
    jobs
        Worker processes. netCDF/HDF5 is not thread-safe, so files are spread
        over processes, each with its own store connection; SQLite's write
        lock serialises their short transactions.
    on_result
        Called with each file's result as it completes (progress reporting).
    position_sigma
        Position uncertainty (m) for the files that give none.
    found_without_event_0
        Let a file without an event-0 epoch found a new site (see
        :func:`ingest_file`); it is still tried last, after the batch's others.
    on_forecast_error
        Called with a site and the reason when its forecast could not be made.
        Each site a batch changed is forecast once, after its last file
        (:func:`gprwarn.site.forecast.refresh_forecast`), not after every file.
    forecast
        False: leave the changed sites' forecasts pending (a scratch store for
        training or evaluation, which never reads them).

    Returns
    -------
    list of FileResult
        In the order the files completed.

    Raises
    ------
    IngestInterrupted
        On Ctrl-C (SIGINT, in the main thread): no file is started after the
        first; the files in flight finish and are reported. A second Ctrl-C
        aborts them (their transactions roll back). The exception holds the
        results and the files not ingested.
    StoreError
        The store cannot be opened or used; the batch stops (the files in
        flight finish and are reported first).
    """
    files = expand_paths(paths)
    settings = settings or WarningSettings()
    results: list[FileResult] = []
    remaining = dict.fromkeys(files)  # in order: what an interruption leaves undone

    def done(result: FileResult) -> None:
        remaining.pop(result.path, None)
        results.append(result)
        if on_result is not None:
            on_result(result)

    db_path = resolve_db(db)  # a URL stays a URL
    # What every file is ingested with (ingest_file's keywords).
    options = {
        "replace": replace,
        "settings": settings,
        "position_sigma": position_sigma,
        "found_without_event_0": found_without_event_0,
        "forecast": False,
    }
    try:
        with _first_interrupt_stops() as stop:
            if jobs <= 1 or len(files) <= 1:
                _serial(db_path, options, files, done, stop)
            else:
                _parallel_batch(db_path, jobs, options, files, done, stop)
            if forecast and not stop.is_set():
                changed = sorted({r.site_id for r in results if r.site_id and r.changed})
                _forecast_sites(db_path, changed, on_forecast_error, stop)
    except KeyboardInterrupt:
        raise IngestInterrupted(results, list(remaining)) from None
    if stop.is_set():
        raise IngestInterrupted(results, list(remaining))
    return results


def _forecast_sites(
    db_path: str,
    site_ids: Sequence[str],
    on_error: Callable[[str, str], None] | None,
    stop: threading.Event,
) -> None:
    """Each changed site's forecast, once, after the batch (an interrupted batch leaves
    the rest pending: they show no forecast until the next ingest)."""
    if not site_ids:
        return
    with open_store(db_path) as store:
        for site_id in site_ids:
            if stop.is_set():
                return
            try:
                refresh_forecast(store, site_id)
            except StoreError:
                raise
            except Exception as exc:  # numerical: the epochs are stored all the same
                if on_error is not None:
                    on_error(site_id, f"{type(exc).__name__}: {exc}")


def _serial(
    db_path: str,
    options: dict[str, Any],
    files: list[str],
    done: Callable[[FileResult], None],
    stop: threading.Event,
) -> None:
    with open_store(db_path) as store:
        # The same two passes as in parallel: a file that would found a site on
        # an epoch other than its event 0 waits for the rest of the batch, so
        # the site's reference does not depend on the order of the paths.
        deferred = []
        for path in files:
            if stop.is_set():
                return
            result = _ingest_or_fail(store, path, defer_new_site=True, **options)
            if result.status == DEFERRED:
                deferred.append(path)
            else:
                done(result)
        for path in deferred:
            if stop.is_set():
                return
            done(_ingest_or_fail(store, path, **options))


def _parallel_batch(
    db_path: str,
    jobs: int,
    options: dict[str, Any],
    files: list[str],
    done: Callable[[FileResult], None],
    stop: threading.Event,
) -> None:
    import multiprocessing

    # Create the store (and run migrations) once, before the workers race to.
    open_store(db_path).close()
    if stop.is_set():
        return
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
    # workers need. Workers inherit the environment when they start, and the
    # fork server learns from it whose death it is to die with.
    extra = {key: os.environ.get(key, "1") for key in _BLAS_THREADS}
    extra.update(forkserver_environment())
    saved = {k: os.environ.get(k) for k in extra}
    os.environ.update(extra)
    try:
        _parallel(context, jobs, db_path, options, files, done, stop)
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _parallel(
    context: Any,
    jobs: int,
    db_path: str,
    options: dict[str, Any],
    files: list[str],
    done: Callable[[FileResult], None],
    stop: threading.Event,
) -> None:
    from concurrent.futures import ProcessPoolExecutor

    # The workers' lifeline: this process holds the only write end. Closing it,
    # or dying, makes every worker exit at once (gprwarn.site.lifeline).
    lifeline, held = context.Pipe(duplex=False)
    pool = ProcessPoolExecutor(
        max_workers=jobs,
        mp_context=context,
        initializer=_worker_init,
        initargs=(db_path, {**options, "settings": options["settings"].to_dict()}, lifeline),
    )
    finished = False
    try:
        # Two passes: a file that would found a site on an epoch other than its
        # event 0 waits until every other file is in, so the reference does not
        # depend on which worker happens to finish first.
        deferred: list[FileResult] = []

        def first_pass(result: FileResult) -> None:
            if result.status == DEFERRED:
                deferred.append(result)
            else:
                done(result)

        _run(pool, _interleave(files), True, first_pass, stop)
        for wave in _founders_first(deferred, files):
            if stop.is_set():
                break
            _run(pool, wave, False, done, stop)
        finished = True
    finally:
        if not finished:
            # A second Ctrl-C, or the pool broke: the workers exit now, and a
            # transaction they were in rolls back.
            held.close()
        pool.shutdown(wait=True, cancel_futures=True)
        held.close()
        lifeline.close()


def _run(
    pool: Any,
    paths: Sequence[str],
    defer_new_site: bool,
    handle: Callable[[FileResult], None],
    stop: threading.Event,
) -> None:
    """Run ``paths`` on the pool, handing each result over as it completes.

    Once ``stop`` is set, or a file raised (a store that cannot be used), the
    files not started are cancelled and those in flight are waited for and
    handed over, so that what was stored is reported; then a failure is raised.
    """
    from concurrent.futures import FIRST_COMPLETED, wait
    from concurrent.futures.process import BrokenProcessPool

    pending = {pool.submit(_worker_ingest, path, defer_new_site) for path in paths}
    failure: BaseException | None = None
    while pending:
        if stop.is_set() or failure is not None:
            for future in pending:
                future.cancel()  # fails, harmlessly, for a file already in a worker
            pending = {f for f in pending if not f.cancelled()}
        # A timeout, so that a Ctrl-C (which only sets ``stop``) is seen promptly.
        complete, pending = wait(pending, timeout=_POLL_S, return_when=FIRST_COMPLETED)
        for future in complete:
            try:
                result = future.result()
            except Exception as exc:
                failure = failure or exc
                continue
            handle(result)
    # A worker that a terminal's Ctrl-C reached before it could ignore it breaks
    # the pool: that is the interruption, not a failure of its own.
    if failure is not None and not (stop.is_set() and isinstance(failure, BrokenProcessPool)):
        raise failure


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
