"""Training and evaluation data: survey files as the sites a monitored store would hold.

:func:`load_sequences` ingests files into a scratch store, so training and
evaluation see exactly the reference, region, noise band and features that
``gprwarn ingest`` gives a site, and returns each site as a
:class:`SiteSequence` with its ground truth. Offline only: nothing on the
monitoring path imports this module.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from gprwarn.core import Observation, Reference, WarningSettings, observe
from gprwarn.learn.inputs import INPUT_VERSION, sequence_inputs
from gprwarn.site.ingest import REJECTED, expand_paths, ingest_paths
from gprwarn.store import open_store
from gprwarn.survey import read_survey


@dataclass(frozen=True, eq=False)
class SiteSequence:
    """One site's epochs as the store keeps them, plus what evaluation needs.

    Attributes
    ----------
    site_id, source
        The site and the file(s) it came from.
    reference
        The site's reference (the one ``ingest`` computed).
    observations
        What the rules see, one per epoch, in time order.
    region_positions
        ``(epochs, region blocks, dims)`` positions of the region's blocks, NaN
        where not detected (the store's copy).
    reference_index
        Position of the reference epoch in ``observations``.
    sigma
        Per-epoch position uncertainty (NaN when unknown).
    truth
        Ground-truth series by name, in time order (synthetic files only).
    opening_height
        The opening's height from the survey file, or None.
    attrs
        The survey's global attributes (campaign parameters among them).
    """

    site_id: str
    source: str
    reference: Reference
    observations: list[Observation]
    region_positions: npt.NDArray[np.float64]
    reference_index: int
    sigma: npt.NDArray[np.float64]
    truth: dict[str, npt.NDArray[np.float64]] = field(default_factory=dict)
    opening_height: float | None = None
    attrs: dict[str, Any] = field(default_factory=dict)

    @property
    def n_epochs(self) -> int:
        return len(self.observations)

    def inputs(self, version: int = INPUT_VERSION) -> npt.NDArray[np.float64]:
        """The model's inputs of every epoch (:mod:`gprwarn.learn.inputs`, that version)."""
        return sequence_inputs(self.reference, self.observations, version)


def load_sequences(
    paths: Sequence[str],
    *,
    settings: Any = None,
    db: str | None = None,
    jobs: int = 1,
    scheduler: str | None = None,
) -> list[SiteSequence]:
    """Ingest survey files into a scratch store and return each site as a :class:`SiteSequence`.

    Going through :func:`gprwarn.site.ingest.ingest_file` means training and
    evaluation see exactly the reference, region, noise band and features a
    monitored site would get.

    Parameters
    ----------
    paths
        Files, directories or globs (as ``gprwarn ingest`` takes them).
    settings
        :class:`~gprwarn.core.WarningSettings` for the sites (default settings).
    db
        The scratch store; a temporary file (removed afterwards) when None.
    jobs
        Worker processes for the barcodes (``ingest_paths``); with
        ``scheduler="local"``, the LocalCluster's workers.
    scheduler
        Score on dask.distributed (:mod:`gprwarn.cluster`): a scheduler's
        address (``tcp://host:8786``) or ``"local"``. Each site is one task,
        ingested into a scratch store of its own on a worker, which is sent
        the files' bytes (no shared filesystem); the sequences are the ones
        this machine would give. None: this machine only.

    Raises
    ------
    ValueError
        When a file is rejected (the message names the file, the field and
        the rule) or no file is found.
    gprwarn.exceptions.ClusterError
        With ``scheduler``: dask.distributed is not installed, the scheduler
        is unreachable or went away, or a site's task lost its worker too often.
    """
    files = expand_paths(paths)
    if not files:
        raise ValueError("no survey file given")
    settings = settings or WarningSettings()
    if scheduler is not None:
        if db is not None:
            raise ValueError(
                "a scratch store (db) is not used on a cluster: give one or the other"
            )
        return _load_on_cluster(files, settings, scheduler, jobs)
    with tempfile.TemporaryDirectory(prefix="gprwarn-learn-") as tmp:
        store_path = db or os.path.join(tmp, "scratch.sqlite")
        # No forecasts: nothing reads them here, and they would cost seconds per site.
        results = ingest_paths(store_path, files, settings=settings, jobs=jobs, forecast=False)
        rejected = [r.message for r in results if r.status == REJECTED]
        if rejected:
            raise ValueError("; ".join(rejected))
        first: dict[str, str] = {}
        by_path = {r.path: r for r in results}
        for path in files:  # the caller's order, not the workers' completion order
            site_id = by_path[path].site_id
            if site_id is not None and site_id not in first:
                first[site_id] = path
        out: list[SiteSequence] = []
        with open_store(store_path) as store:
            for site_id, source in first.items():
                survey = read_survey(source)
                height = None if survey.opening is None else float(survey.opening.height)
                site = store.get_site(site_id)
                assert site is not None
                reference = Reference.from_dict(site.reference)
                records = store.epochs(site_id)
                observations = [observe(r) for r in records]
                times = [r.time_ns for r in records]
                truth: dict[str, npt.NDArray[np.float64]] = {}
                names = set().union(*(r.truth for r in records))
                for name in sorted(names):
                    truth[name] = np.array([r.truth.get(name, math.nan) for r in records])
                out.append(
                    SiteSequence(
                        site_id=site_id,
                        source=source,
                        reference=reference,
                        observations=observations,
                        region_positions=np.stack([r.region_positions for r in records]),
                        reference_index=times.index(reference.time_ns),
                        sigma=np.array([np.nan if r.sigma is None else r.sigma for r in records]),
                        truth=truth,
                        opening_height=height,
                        attrs=dict(survey.attrs),
                    )
                )
    return out


def _site_groups(files: Sequence[str]) -> list[list[str]]:
    """The files by site, each site's in the caller's order, sites by their first file.

    A site's files must be ingested together, in order (its first founds it);
    a file whose site cannot be read here goes alone, and ingesting it says why.
    """
    import netCDF4

    groups: dict[str, list[str]] = {}
    for path in files:
        try:
            with netCDF4.Dataset(path) as ds:
                site = f"site {str(ds.getncattr('site_id')).strip()}"
        except Exception:  # unreadable, or no site_id: the reader names the problem
            site = f"file {path}"
        groups.setdefault(site, []).append(path)
    return list(groups.values())


def _file_bytes(path: str) -> tuple[str, bytes | None]:
    """A file's name and bytes; None for a file that is not there (its task says so)."""
    try:
        with open(path, "rb") as f:
            return path, f.read()
    except FileNotFoundError:
        return path, None
    except OSError as exc:
        raise ValueError(f"{path}: (file): cannot be read: {exc.strerror or exc}") from None


def load_site_task(files: list[tuple[str, bytes | None]], settings: Any) -> list[SiteSequence]:
    """Run on a worker: one site's files (name, bytes) as :func:`load_sequences` gives them.

    The bytes are written under the files' own names into a scratch directory
    and ingested into a scratch store there; the sequences and any error name
    the caller's files, not the scratch copies. A file without bytes (not
    found by the caller) is rejected as a missing file is.
    """
    with tempfile.TemporaryDirectory(prefix="gprwarn-score-") as tmp:
        names: dict[str, str] = {}  # scratch copy -> the caller's name
        for k, (name, data) in enumerate(files):
            copy = os.path.join(tmp, str(k), os.path.basename(name))
            os.mkdir(os.path.dirname(copy))
            if data is not None:
                with open(copy, "wb") as f:
                    f.write(data)
            names[copy] = name
        try:
            sequences = load_sequences(list(names), settings=settings)
        except ValueError as exc:
            message = str(exc)
            for copy, name in names.items():
                message = message.replace(copy, name)
            raise ValueError(message) from None
    return [dataclasses.replace(s, source=names[s.source]) for s in sequences]


def _load_on_cluster(
    files: Sequence[str], settings: Any, scheduler: str, jobs: int
) -> list[SiteSequence]:
    from gprwarn.cluster import as_completed
    from gprwarn.exceptions import TaskLost

    groups = _site_groups(files)
    tasks = ([_file_bytes(path) for path in group] for group in groups)  # read as sent
    by_group: dict[int, list[SiteSequence]] = {}
    errors: dict[int, BaseException] = {}
    for k, sequences, error in as_completed(
        functools.partial(load_site_task, settings=settings),
        tasks,
        scheduler=scheduler,
        jobs=jobs,
        name="gprwarn-score",
    ):
        if isinstance(error, TaskLost):  # say whose task it was
            errors[k] = TaskLost(f"{', '.join(groups[k])}: {error}")
        elif error is not None:
            errors[k] = error
        else:
            by_group[k] = sequences
    if errors:  # every rejected file named, in the caller's order, as ingest_paths does
        ordered = [errors[k] for k in sorted(errors)]
        if all(isinstance(e, ValueError) for e in ordered):
            raise ValueError("; ".join(str(e) for e in ordered))
        raise next(e for e in ordered if not isinstance(e, ValueError))  # a cluster's trouble
    return [s for k in range(len(groups)) for s in by_group[k]]
