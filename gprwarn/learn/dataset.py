"""Training and evaluation data: survey files as the sites a monitored store would hold.

:func:`load_sequences` ingests files into a scratch store, so training and
evaluation see exactly the reference, region, noise band and features that
``gprwarn ingest`` gives a site, and returns each site as a
:class:`SiteSequence` with its ground truth. Offline only: nothing on the
monitoring path imports this module.
"""

from __future__ import annotations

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
    paths: Sequence[str], *, settings: Any = None, db: str | None = None, jobs: int = 1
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
        Worker processes for the barcodes (``ingest_paths``).

    Raises
    ------
    ValueError
        When a file is rejected (the message names the file, the field and
        the rule) or no file is found.
    """
    files = expand_paths(paths)
    if not files:
        raise ValueError("no survey file given")
    settings = settings or WarningSettings()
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
