"""A site's records, computed from a survey file: its reference, region and epochs.

What ``ingest`` stores for a site seen first (:func:`new_site`) and for each
of its epochs (:func:`epoch_record`), and the same features for a file on its
own (:func:`survey_features`, what ``gprwarn features`` prints). The choice of
the reference epoch (:func:`reference_index`) and of the opening's centre
(:func:`opening_center`) is made here and only here.
"""

from __future__ import annotations

import dataclasses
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
from gprwarn.exceptions import SurveyError
from gprwarn.movement import (
    choose_anchors,
    max_z_threshold,
    movement_statistics,
    pair_sigma,
    positions_of,
    register,
)
from gprwarn.noise import estimate_drop_std, estimate_noise_band, estimate_untracked_band
from gprwarn.store import EpochRecord, SiteRecord
from gprwarn.survey import Violation
from gprwarn.topology import (
    barcodes,
    features,
    nearest_blocks,
    region_cloud,
    seen_by_reference,
    select_region,
)
from gprwarn.topology.distances import diagram_distances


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


#: Fewest blocks a Rips complex can hold a loop with: three always fill a triangle.
MIN_LOOP_BLOCKS = 4
#: Widest angle, seen from the opening's centre, between neighbouring region
#: blocks of a 2-D reference (docs/MONITORING.md): across a gap of a quarter
#: turn the opening's loop is born at 1.41 R and dies at about 1.73 R, so less
#: than a fifth of a whole ring's bar is left, no longer than the small loops
#: between neighbouring blocks, which then pass for the opening's hole.
MAX_REFERENCE_GAP_DEG = 90.0


def is_reference_file(survey: Any) -> bool:
    """Whether a file's reference epoch would found its site: it has event 0, or no events.

    A file whose epochs are all later events founds a site only when no file
    with its event 0 ever arrives.
    """
    return survey.events is None or bool((survey.events == 0).any())


def reference_problems(survey: Any, settings: WarningSettings, name: str) -> list[Violation]:
    """Why the file's reference epoch cannot found a site that can be watched; [] when it can.

    The checks :func:`new_site` runs (and ``gprwarn validate`` with it), each a
    :class:`~gprwarn.survey.Violation` naming the file, the positions and the rule:

    - coverage: no more of the blocks nearest the opening undetected than the
      coverage rule allows a later epoch (``max_missing_fraction``); a block
      undetected in the reference is placed where the file's nearest epoch in
      time saw it, and one the file never locates counts as in the region
      when fewer blocks than the region holds are located;
    - a loop around the opening: at least :data:`MIN_LOOP_BLOCKS` region
      blocks, in 2-D no gap wider than :data:`MAX_REFERENCE_GAP_DEG` around
      the opening's centre, and an H1 bar at all.

    Parameters
    ----------
    survey : gprwarn.survey.Survey
    settings
        The new site's settings (its region size and coverage limit).
    name
        The file's name, for the messages.
    """
    index, positions, _, cloud = _reference_region(survey, settings)
    return _reference_problems(survey, settings, index, positions, cloud, name)


def _reference_region(
    survey: Any, settings: WarningSettings
) -> tuple[int, npt.NDArray[np.float64], npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """The reference epoch, its positions, the region's block ids and its detected cloud.

    An untracked survey's region has no ids (an empty array): it is the
    detected blocks nearest the opening, chosen again in every epoch.
    """
    index = reference_index(survey)
    positions = survey.positions[index]
    if not survey.tracked:
        cloud = nearest_blocks(positions, _center(survey, positions), settings.region_size)
        return index, positions, np.empty(0, dtype=np.int64), cloud
    detected = int(np.isfinite(positions).all(axis=1).sum())
    k = min(settings.region_size, detected)
    region_ids = np.asarray(
        select_region(positions, survey.block_ids, center=opening_center(survey, positions), k=k),
        dtype=np.int64,
    )
    cloud, _ = region_cloud(positions, survey.block_ids, region_ids)
    return index, positions, region_ids, np.asarray(cloud, dtype=np.float64)


def _center(survey: Any, positions: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The opening's centre, or the detected blocks' centroid where the file gives no opening."""
    center = opening_center(survey, positions)
    if center is None:
        center = positions[np.isfinite(positions).all(axis=1)].mean(axis=0)
    return center


def _reference_problems(
    survey: Any,
    settings: WarningSettings,
    index: int,
    positions: npt.NDArray[np.float64],
    cloud: npt.NDArray[np.float64],
    name: str,
) -> list[Violation]:
    variable = "x/y" if survey.dims == 2 else "x/y/z"
    when = np.datetime_as_string(survey.times[index], unit="s")
    event = "" if survey.events is None else f", event {int(survey.events[index])}"
    head = f"as the reference of site {survey.site_id!r} (epoch {when}Z{event}): "
    problems: list[Violation] = []

    def breach(rule: str) -> None:
        problems.append(Violation(name, variable, head + rule))

    center = opening_center(survey, positions)
    detected_ref = np.isfinite(positions).all(axis=1)
    if center is None:
        center = positions[detected_ref].mean(axis=0)

    # An untracked file cannot say which of its reference's blocks went undetected
    # (a slot is no block): its later epochs are counted against the reference's
    # region instead (coverage_radius).
    missing, size = (
        _reference_coverage(survey, index, center, settings.region_size)
        if survey.tracked
        else (0, 1)
    )
    limit = settings.max_missing_fraction
    if missing / max(size, 1) > limit:
        breach(
            f"{missing} of the {size} blocks nearest the opening are undetected, more than "
            f"{limit:.0%} (the coverage rule): a site founded on it would not see its hole; "
            "survey the reference again, or ingest a more complete event 0 first"
        )
    loop = "no loop around the opening: "
    if len(cloud) < MIN_LOOP_BLOCKS:
        breach(
            f"{loop}its region has {len(cloud)} block{'s' * (len(cloud) != 1)} (the "
            f"{settings.region_size} nearest the opening, --region-size; "
            f"{int(detected_ref.sum())} detected), a loop needs at least {MIN_LOOP_BLOCKS} "
            "all round the opening"
        )
        return problems
    if survey.dims == 2:
        gap = _widest_gap_deg(cloud, center)
        if gap > MAX_REFERENCE_GAP_DEG:
            breach(
                f"{loop}its {len(cloud)} region blocks leave a {gap:.0f} degree gap around "
                f"its centre (at most {MAX_REFERENCE_GAP_DEG:.0f}); the blocks must ring the "
                "opening, a survey of the crown only cannot be watched (docs/MONITORING.md)"
            )
    length = float(features(barcodes(cloud, maxdim=1))["h1_longest_length"])
    if not (math.isfinite(length) and length > 0):
        breach(
            f"{loop}its {len(cloud)} region blocks ring no hole (no H1 bar); a loop needs "
            f"at least {MIN_LOOP_BLOCKS} blocks all round the opening, not on a line"
        )
    return problems


def _reference_coverage(
    survey: Any, index: int, center: npt.NDArray[np.float64], region_size: int
) -> tuple[int, int]:
    """(undetected, size) of the region the reference would have had with every block seen."""
    seen = np.isfinite(survey.positions).all(axis=2)  # (epochs, blocks)
    n_blocks = survey.n_blocks
    size = min(region_size, n_blocks)
    # Each block where the file saw it nearest in time to the reference.
    times = survey.times.astype("datetime64[ns]").astype(np.int64)
    distance = np.abs(times - times[index]).astype(np.float64)
    cost = np.where(seen, distance[:, None], np.inf)
    nearest = np.argmin(cost, axis=0)
    columns = np.arange(n_blocks)
    located = np.isfinite(cost[nearest, columns])
    where = survey.positions[nearest, columns]
    radius = np.linalg.norm(where[located] - center[None, :], axis=1)
    order = np.argsort(radius, kind="stable")[:size]
    undetected = int((~seen[index][np.nonzero(located)[0][order]]).sum())
    return undetected + max(size - len(order), 0), size


def _widest_gap_deg(cloud: npt.NDArray[np.float64], center: npt.NDArray[np.float64]) -> float:
    """The widest angle between neighbouring blocks of a 2-D cloud, seen from ``center``."""
    angles = np.sort(np.arctan2(cloud[:, 1] - center[1], cloud[:, 0] - center[0]))
    gaps = np.diff(np.r_[angles, angles[0] + 2 * np.pi])
    return float(np.degrees(gaps.max()))


def new_site(survey: Any, settings: WarningSettings, name: str = "(survey)") -> SiteRecord:
    """Choose the reference epoch, the region and the noise band of a site seen first here.

    Raises
    ------
    SurveyError
        Listing :func:`reference_problems`: a reference that rings no loop
        around the opening, or misses too many of its blocks, founds no site.
    """
    index, positions, region_ids, cloud = _reference_region(survey, settings)
    problems = _reference_problems(survey, settings, index, positions, cloud, name)
    if problems:
        raise SurveyError(problems)
    reference_features = features(barcodes(cloud, maxdim=1))
    sigma = survey.uncertainty(index)
    if not survey.tracked:
        return _untracked_site(survey, settings, index, positions, cloud, reference_features)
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
        region_positions=region_positions(positions, survey.block_ids, region_ids).tolist(),
        **_anchors(survey, positions, region_ids),
    )
    return SiteRecord(
        site_id=survey.site_id,
        reference_ns=reference.time_ns,
        region_ids=region_ids,
        reference=reference.to_dict(),
        settings=_site_settings(settings, "tracked").to_dict(),
    )


def _untracked_site(
    survey: Any,
    settings: WarningSettings,
    index: int,
    positions: npt.NDArray[np.float64],
    cloud: npt.NDArray[np.float64],
    reference_features: dict[str, float],
) -> SiteRecord:
    """An untracked site: no region ids, no anchors, the band of a region chosen per epoch.

    Its learned model is one trained on untracked sites (:func:`_site_settings`):
    a tracked region's features are not an untracked one's (its birth moves
    with every block that comes or goes at the edge).
    """
    center = _center(survey, positions)
    detected = positions[np.isfinite(positions).all(axis=1)]
    radius = coverage_radius(detected, center, len(cloud))
    # The blocks a later epoch's region can be matched against: those near the
    # region (a block further out is never among its nearest).
    kept = np.linalg.norm(detected - center, axis=1) <= 2 * radius
    length = float(reference_features["h1_longest_length"])
    sigma = survey.uncertainty(index)
    reference = Reference(
        time_ns=int(survey.times[index].astype("datetime64[ns]").astype(np.int64)),
        h1_longest_length=length,
        h1_count=float(reference_features["h1_count"]),
        sigma=sigma,
        n_region=len(cloud),
        band=None,
        long_threshold=float(reference_features["long_threshold"]),
        filter_value=float(reference_features["filter_value"]),
        region_positions=cloud.tolist(),
        center=[float(c) for c in center],
        block_tracking=survey.block_tracking,
        h1_longest_death=float(reference_features["h1_longest_birth"]) + length,
        coverage_radius=radius,
        reference_blocks=detected[kept].tolist(),
        match_radius=0.5 * float(reference_features["spacing"]),
    )
    if sigma is not None and sigma > 0:
        band = estimate_untracked_band(
            positions,
            lambda points: untracked_region(points, reference)[0],
            sigma,
            band_z=settings.band_z,
            samples=settings.noise_samples,
        )
        reference = dataclasses.replace(reference, band=band)
    return SiteRecord(
        site_id=survey.site_id,
        reference_ns=reference.time_ns,
        region_ids=np.empty(0, dtype=np.int64),
        reference=reference.to_dict(),
        settings=_site_settings(settings, survey.block_tracking).to_dict(),
    )


def _site_settings(settings: WarningSettings, block_tracking: str) -> WarningSettings:
    """The settings a new site stores: its model one trained on sites of its tracking."""
    if settings.extra.get("model") is None:
        return settings
    from gprwarn.learn.rule import model_for  # only for a site that names a model

    chosen = model_for(settings.extra["model"], block_tracking)
    return dataclasses.replace(settings, extra={**settings.extra, "model": chosen})


def coverage_radius(
    detected: npt.NDArray[np.float64], center: npt.NDArray[np.float64], k: int
) -> float:
    """The radius an untracked epoch's blocks are counted in for the coverage rule.

    Half-way between the reference's ``k``-th and ``k + 1``-th nearest detected
    blocks (the ``k``-th itself when there are no more): the reference counts
    exactly its ``k`` region blocks in it. A later epoch that counts fewer
    missed blocks (or lost them from the survey), since convergence and fallen
    blocks only move blocks inwards, into the circle.
    """
    radius = np.sort(np.linalg.norm(detected - center, axis=1))
    if len(radius) > k:
        return float(0.5 * (radius[k - 1] + radius[k]))
    return float(radius[k - 1])


def _anchors(
    survey: Any, positions: npt.NDArray[np.float64], region_ids: npt.NDArray[np.int64]
) -> dict[str, Any]:
    """The reference's far-field blocks the movement channel registers each epoch on.

    With the opening's centre the ring's convergence is measured towards (the
    detected blocks' centroid where the file gives no opening, as the region's
    choice does).
    """
    center = opening_center(survey, positions)
    if center is None:
        center = positions[np.isfinite(positions).all(axis=1)].mean(axis=0)
    anchor_ids = choose_anchors(positions, survey.block_ids, center, region_ids)
    return {
        "anchor_ids": [int(b) for b in anchor_ids],
        "anchor_positions": positions_of(positions, survey.block_ids, anchor_ids).tolist(),
        "center": [float(c) for c in center],
    }


def movement(
    survey: Any, index: int, reference: dict[str, Any], epoch_positions: npt.NDArray[np.float64]
) -> dict[str, float]:
    """The movement channel's statistics of one epoch (docs/MONITORING.md).

    The epoch is registered on the reference's anchors
    (:func:`gprwarn.movement.register`), then its region blocks' displacements
    are measured against the reference's. Every key is present; NaN, with a
    ``move_unusable`` code, where they cannot be measured.
    ``move_max_z_limit`` is what noise alone exceeds once in 15,000 epochs over
    the blocks measured, so the rule reads the threshold with the statistic.
    """
    anchor_ids = np.asarray(reference["anchor_ids"], dtype=np.int64)
    sigma = pair_sigma(reference.get("sigma"), survey.uncertainty(index))
    registration = register(
        np.asarray(reference["anchor_positions"], dtype=np.float64).reshape(-1, survey.dims),
        positions_of(survey.positions[index], survey.block_ids, anchor_ids),
        sigma,
    )
    values = movement_statistics(
        np.asarray(reference["region_positions"], dtype=np.float64),
        epoch_positions,
        registration,
        np.asarray(reference["center"], dtype=np.float64),
        sigma,
    ).values
    blocks = values["move_blocks"]
    usable = math.isfinite(blocks) and blocks > 0
    values["move_max_z_limit"] = max_z_threshold(int(blocks), survey.dims) if usable else math.nan
    return values


def region_positions(
    positions: npt.NDArray[np.float64],
    block_ids: npt.NDArray[np.int64],
    region_ids: npt.NDArray[np.int64],
) -> npt.NDArray[np.float64]:
    """The region's positions in region order, NaN for blocks absent from the file.

    What the store keeps of an epoch (``EpochRecord.region_positions``).
    """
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


def reference_diagrams(site: SiteRecord) -> list[npt.NDArray[np.float64]] | None:
    """The H0 and H1 diagrams of the site's reference region (None for a store too old).

    Computed again from the stored reference positions (about a millisecond
    for 42 blocks) rather than stored: they are those positions' barcodes.
    """
    positions = site.reference.get("region_positions")
    if positions is None:
        return None
    cloud = np.asarray(positions, dtype=np.float64).reshape(len(positions), -1)
    cloud = cloud[np.isfinite(cloud).all(axis=1)]
    return [np.asarray(d, dtype=np.float64) for d in barcodes(cloud, maxdim=1)[:2]]


def epoch_record(
    survey: Any,
    index: int,
    site: SiteRecord,
    digest: str,
    source: str,
    content_hash: str,
    reference_barcodes: list[npt.NDArray[np.float64]] | None = None,
) -> EpochRecord:
    """One epoch of ``survey`` as the store keeps it for ``site``: region, barcodes, features.

    Where the epoch missed region blocks, the features carry the reference's
    longest H1 bar on the same blocks, and (only where the drop would leave
    the site's band) the noise band's spread on them. The features also carry
    the bottleneck and Wasserstein distances of the epoch's diagrams to the
    reference's (``reference_barcodes``, :func:`reference_diagrams`; computed
    here when not given).
    """
    positions = survey.positions[index]
    reference = site.reference
    if reference.get("block_tracking", "tracked") != "tracked":
        return _untracked_epoch(
            survey, index, site, digest, source, content_hash, reference_barcodes
        )
    cloud, n_missing = region_cloud(positions, survey.block_ids, site.region_ids)
    diagrams = barcodes(cloud, maxdim=1) if len(cloud) else [np.empty((0, 2))] * 2
    thresholds = {
        "long_threshold": reference.get("long_threshold"),
        "filter_value": reference.get("filter_value"),
    }
    feats = features(diagrams, **thresholds) if len(cloud) else {}
    if reference_barcodes is None:
        reference_barcodes = reference_diagrams(site)
    if reference_barcodes is not None and len(cloud):
        feats.update(diagram_distances(diagrams, reference_barcodes))
    epoch_positions = region_positions(positions, survey.block_ids, site.region_ids)
    if n_missing and len(cloud) and reference.get("region_positions") is not None:
        same_blocks = _same_blocks(
            np.asarray(reference["region_positions"], dtype=np.float64), epoch_positions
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
    # A site founded before the movement channel has no anchors: no statistics.
    moved = (
        {}
        if reference.get("anchor_ids") is None
        else movement(survey, index, reference, epoch_positions)
    )
    origin = (digest, source, content_hash)
    return _record(survey, index, origin, epoch_positions, n_missing, diagrams, feats, moved)


def _record(
    survey: Any,
    index: int,
    origin: tuple[str, str, str],
    region: npt.NDArray[np.float64],
    n_missing: int,
    diagrams: Any,
    feats: dict[str, Any],
    moved: dict[str, Any],
) -> EpochRecord:
    """The stored epoch: ``origin`` is (digest, source file, the file's content hash)."""
    digest, source, content_hash = origin
    return EpochRecord(
        site_id=survey.site_id,
        time_ns=int(survey.times[index].astype("datetime64[ns]").astype(np.int64)),
        digest=digest,
        source=source,
        file_hash=content_hash,
        event=None if survey.events is None else int(survey.events[index]),
        sigma=survey.uncertainty(index),
        region_positions=region,
        n_missing=int(n_missing),
        diagrams=[np.asarray(d, dtype=np.float64) for d in diagrams[:2]],
        features={k: float(v) for k, v in feats.items()},
        truth=_truth(survey, index),
        movement={k: float(v) for k, v in moved.items()},
    )


def _truth(survey: Any, index: int) -> dict[str, float]:
    truth = {}
    for name, values in survey.truth.items():
        values = np.asarray(values)
        if values.ndim == 1 and values.dtype.kind in "iufb":
            truth[name] = float(values[index])
    return truth


def untracked_region(
    positions: npt.NDArray[np.float64], reference: Reference
) -> tuple[npt.NDArray[np.float64], int]:
    """An untracked epoch's region and its count of missing blocks.

    The region is the reference's number of region blocks nearest the
    opening's centre among the epoch's blocks that lie where the reference
    saw rock or in the opening (:func:`gprwarn.topology.seen_by_reference`),
    NaN rows where there are fewer. Missing is how many fewer of those
    blocks than the region holds lie within the reference's
    :func:`coverage_radius`: which blocks went undetected is unknown, how
    many is not.
    """
    assert reference.center is not None and reference.coverage_radius is not None
    center = np.asarray(reference.center, dtype=np.float64)
    detected = positions[np.isfinite(positions).all(axis=1)]
    if reference.reference_blocks is not None and reference.match_radius is not None:
        ring = np.asarray(reference.region_positions, dtype=np.float64)
        nearest = float(np.linalg.norm(ring - center, axis=1).min())
        seen = seen_by_reference(
            detected,
            np.asarray(reference.reference_blocks, dtype=np.float64),
            center,
            reference.match_radius,
            nearest - reference.match_radius,
        )
        detected = detected[seen]
    cloud = nearest_blocks(detected, center, reference.n_region)
    region = np.full((reference.n_region, positions.shape[1]), np.nan)
    region[: len(cloud)] = cloud
    inside = int((np.linalg.norm(detected - center, axis=1) <= reference.coverage_radius).sum())
    return region, max(reference.n_region - inside, 0)


def _untracked_epoch(
    survey: Any,
    index: int,
    site: SiteRecord,
    digest: str,
    source: str,
    content_hash: str,
    reference_barcodes: list[npt.NDArray[np.float64]] | None,
) -> EpochRecord:
    """One epoch of an untracked survey: its own region, its barcodes, no movement.

    The diagram distances are to the reference region's diagrams, as a
    tracked epoch's are: a barcode needs no block identities.
    """
    reference = Reference.from_dict(site.reference)
    region, n_missing = untracked_region(survey.positions[index], reference)
    cloud = region[np.isfinite(region).all(axis=1)]
    diagrams = barcodes(cloud, maxdim=1) if len(cloud) else [np.empty((0, 2))] * 2
    thresholds = {
        "long_threshold": reference.long_threshold,
        "filter_value": reference.filter_value,
    }
    feats = features(diagrams, **thresholds) if len(cloud) else {}
    if reference_barcodes is None:
        reference_barcodes = reference_diagrams(site)
    if reference_barcodes is not None and len(cloud):
        feats.update(diagram_distances(diagrams, reference_barcodes))
    return _record(
        survey, index, (digest, source, content_hash), region, n_missing, diagrams, feats, {}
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
        ``thresholds`` and ``epochs`` (time, event, blocks, missing, features),
        ``block_tracking``; an untracked survey's region is chosen in every
        epoch (its ``missing`` is 0: which blocks went undetected is unknown).
    """
    reference = reference_index(survey)
    ref_positions = survey.positions[reference]
    center = opening_center(survey, ref_positions)
    region = select_region(ref_positions, survey.block_ids, center=center, k=region_size)
    if center is None:
        detected = np.isfinite(ref_positions).all(axis=1)
        center = ref_positions[detected].mean(axis=0)

    def cloud_of(epoch: int) -> tuple[npt.NDArray[np.float64], int]:
        if survey.tracked:
            return region_cloud(survey.positions[epoch], survey.block_ids, region)
        # Untracked: no ids to follow, the region is chosen again in each epoch.
        return nearest_blocks(survey.positions[epoch], center, region_size), 0

    ref_cloud, _ = cloud_of(reference)
    ref_features = features(barcodes(ref_cloud))
    thresholds = {
        "spacing": ref_features["spacing"],
        "long_threshold": ref_features["long_threshold"],
        "filter_value": ref_features["filter_value"],
    }
    epochs = []
    for epoch in range(survey.n_epochs):
        cloud, missing = cloud_of(epoch)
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
            # An untracked survey's slots are no blocks: its region has no ids.
            "block_ids": [int(b) for b in region] if survey.tracked else [],
        },
        "block_tracking": survey.block_tracking,
        "thresholds": thresholds,
        "epochs": epochs,
    }
