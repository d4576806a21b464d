"""A site's records, computed from a survey file: its reference, region and epochs.

What ``ingest`` stores for a site seen first (:func:`new_site`) and for each
of its epochs (:func:`epoch_record`), and the same features for a file on its
own (:func:`survey_features`, what ``gprwarn features`` prints). The choice of
the reference epoch (:func:`reference_index`) and of the opening's centre
(:func:`opening_center`) is made here and only here.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from gprwarn.core import (
    SAME_BLOCKS_DROP_STD,
    SAME_BLOCKS_REFERENCE,
    Observation,
    Reference,
    WarningSettings,
    drop_band,
    relative_drop,
)
from gprwarn.noise import estimate_drop_std, estimate_noise_band
from gprwarn.store import EpochRecord, SiteRecord
from gprwarn.topology import barcodes, features, region_cloud, select_region


def reference_index(survey: Any) -> int:
    """The epoch a new site is referred to: event 0 if the file has one, else its earliest."""
    if survey.events is not None:
        zero = np.nonzero(survey.events == 0)[0]
        if zero.size:
            return int(zero[np.argmin(survey.times[zero])])
    return int(np.argmin(survey.times))


def opening_center(
    survey: Any, positions: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64] | None:
    """The opening's centre for the region of ``positions`` (an epoch), or None without one."""
    if survey.opening is None:
        return None
    center = survey.opening.center
    if positions.shape[1] == 3:
        # The opening is given in plan (x, y); centre it at the blocks' mean height.
        center = np.r_[center, np.nanmean(positions[:, 2])]
    return center


def new_site(survey: Any, settings: WarningSettings) -> SiteRecord:
    """Choose the reference epoch, the region and the noise band of a site seen first here."""
    index = reference_index(survey)
    positions = survey.positions[index]
    detected = int(np.isfinite(positions).all(axis=1).sum())
    k = min(settings.region_size, detected)
    region_ids = np.asarray(
        select_region(positions, survey.block_ids, center=opening_center(survey, positions), k=k),
        dtype=np.int64,
    )
    cloud, _ = region_cloud(positions, survey.block_ids, region_ids)
    reference_features = features(barcodes(cloud, maxdim=1))
    sigma = survey.uncertainty(index)
    band = None
    if sigma is not None and sigma > 0:
        band = estimate_noise_band(
            cloud, sigma, band_z=settings.band_z, samples=settings.noise_samples
        )
    reference = Reference(
        time_ns=int(survey.times[index].astype("datetime64[ns]").astype(np.int64)),
        h1_longest_length=float(reference_features["h1_longest_length"]),
        h1_count=float(reference_features["h1_count"]),
        sigma=sigma,
        n_region=len(region_ids),
        band=band,
        long_threshold=float(reference_features["long_threshold"]),
        filter_value=float(reference_features["filter_value"]),
        region_positions=_region_positions(positions, survey.block_ids, region_ids).tolist(),
    )
    return SiteRecord(
        site_id=survey.site_id,
        reference_ns=reference.time_ns,
        region_ids=region_ids,
        reference=reference.to_dict(),
        settings=settings.to_dict(),
    )


def _region_positions(
    positions: npt.NDArray[np.float64],
    block_ids: npt.NDArray[np.int64],
    region_ids: npt.NDArray[np.int64],
) -> npt.NDArray[np.float64]:
    """The region's positions in region order, NaN for blocks absent from the file."""
    order = np.argsort(block_ids)
    where = np.searchsorted(block_ids[order], region_ids)
    where = np.clip(where, 0, len(block_ids) - 1)
    found = block_ids[order][where] == region_ids
    out = np.full((len(region_ids), positions.shape[1]), np.nan)
    out[found] = positions[order][where[found]]
    return out


def _same_blocks(
    reference_positions: npt.NDArray[np.float64], region_positions: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """The reference's region blocks that this epoch detected too."""
    detected = np.isfinite(region_positions).all(axis=1)
    detected &= np.isfinite(reference_positions).all(axis=1)
    return reference_positions[detected]


def epoch_record(
    survey: Any, index: int, site: SiteRecord, digest: str, source: str, content_hash: str
) -> EpochRecord:
    """One epoch of ``survey`` as the store keeps it for ``site``: region, barcodes, features.

    Where the epoch missed region blocks, the features carry the reference's
    longest H1 bar on the same blocks, and (only where the drop would leave
    the site's band) the noise band's spread on them.
    """
    positions = survey.positions[index]
    cloud, n_missing = region_cloud(positions, survey.block_ids, site.region_ids)
    diagrams = barcodes(cloud, maxdim=1) if len(cloud) else [np.empty((0, 2))] * 2
    reference = site.reference
    thresholds = {
        "long_threshold": reference.get("long_threshold"),
        "filter_value": reference.get("filter_value"),
    }
    feats = features(diagrams, **thresholds) if len(cloud) else {}
    region_positions = _region_positions(positions, survey.block_ids, site.region_ids)
    if n_missing and len(cloud) and reference.get("region_positions") is not None:
        same_blocks = _same_blocks(
            np.asarray(reference["region_positions"], dtype=np.float64), region_positions
        )
        length_ref = float(features(barcodes(same_blocks))["h1_longest_length"])
        feats[SAME_BLOCKS_REFERENCE] = length_ref
        # The band on the detected blocks can only widen the site's band, so it is
        # estimated (32 barcodes, about 40 ms) only where the rules would find the drop
        # outside the site's band: a drop inside it stays inside.
        ref = Reference.from_dict(reference)
        obs = Observation(0, feats, survey.uncertainty(index), n_missing, len(site.region_ids))
        bounds, band = drop_band(ref, obs), ref.band  # bounds is None exactly when band is
        holed = math.isfinite(length_ref) and length_ref > 0  # the same blocks ring a hole
        if holed and bounds is not None and band is not None and band.sigma > 0:
            if len(same_blocks) >= 3 and not bounds[0] <= relative_drop(ref, obs) <= bounds[1]:
                feats[SAME_BLOCKS_DROP_STD] = estimate_drop_std(same_blocks, band.sigma)
    truth = {}
    for name, values in survey.truth.items():
        values = np.asarray(values)
        if values.ndim == 1 and values.dtype.kind in "iufb":
            truth[name] = float(values[index])
    return EpochRecord(
        site_id=survey.site_id,
        time_ns=int(survey.times[index].astype("datetime64[ns]").astype(np.int64)),
        digest=digest,
        source=source,
        file_hash=content_hash,
        event=None if survey.events is None else int(survey.events[index]),
        sigma=survey.uncertainty(index),
        region_positions=region_positions,
        n_missing=int(n_missing),
        diagrams=[np.asarray(d, dtype=np.float64) for d in diagrams[:2]],
        features={k: float(v) for k, v in feats.items()},
        truth=truth,
    )


def survey_features(survey: Any, *, region_size: int = 42) -> dict[str, Any]:
    """Region, thresholds and per-epoch features of a survey, as plain Python data.

    Parameters
    ----------
    survey : gprwarn.survey.Survey
    region_size : int
        Region size (``--region-size``; the JSON keeps the key ``k``).

    Returns
    -------
    dict
        ``site_id``, ``region`` (reference epoch, centre, block ids),
        ``thresholds`` and ``epochs`` (time, event, blocks, missing, features).
    """
    reference = reference_index(survey)
    ref_positions = survey.positions[reference]
    center = opening_center(survey, ref_positions)
    region = select_region(ref_positions, survey.block_ids, center=center, k=region_size)
    if center is None:
        detected = np.isfinite(ref_positions).all(axis=1)
        center = ref_positions[detected].mean(axis=0)

    ref_cloud, _ = region_cloud(ref_positions, survey.block_ids, region)
    ref_features = features(barcodes(ref_cloud))
    thresholds = {
        "spacing": ref_features["spacing"],
        "long_threshold": ref_features["long_threshold"],
        "filter_value": ref_features["filter_value"],
    }
    epochs = []
    for epoch in range(survey.n_epochs):
        cloud, missing = region_cloud(survey.positions[epoch], survey.block_ids, region)
        values = features(
            barcodes(cloud),
            long_threshold=thresholds["long_threshold"],
            filter_value=thresholds["filter_value"],
        )
        epochs.append(
            {
                "epoch": epoch,
                "time": str(np.datetime_as_string(survey.times[epoch], unit="s")),
                "event": None if survey.events is None else int(survey.events[epoch]),
                "blocks": len(cloud),
                "missing": missing,
                "features": values,
            }
        )
    return {
        "site_id": survey.site_id,
        "region": {
            "reference_epoch": reference,
            "k": region_size,
            "center": [float(c) for c in center],
            "block_ids": [int(b) for b in region],
        },
        "thresholds": thresholds,
        "epochs": epochs,
    }
