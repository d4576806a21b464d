"""The region of interest: the blocks nearest the opening, chosen once and followed by id.

The study picks the 42 blocks nearest the tunnel on the natural (reference)
state. Distance is taken to the opening's centre, so for rock all around the
opening the region is a ring of blocks around it and the longest H1 bar of the
region is the tunnel's own hole. Later epochs keep the same block ids: a block
missing from a later epoch is dropped from that epoch and counted, never
replaced by the next-nearest block.

Untracked surveys (``block_tracking = "none"``) have no ids to follow: their
region is chosen again in every epoch, the same way, by geometry alone
(:func:`nearest_blocks`; docs/TOPOLOGY.md gives the reasons).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["nearest_blocks", "region_cloud", "seen_by_reference", "select_region"]


def select_region(
    positions: npt.ArrayLike,
    block_ids: npt.ArrayLike,
    center: npt.ArrayLike | None = None,
    k: int = 42,
) -> npt.NDArray[np.int64]:
    """Block ids of the ``k`` detected blocks nearest the opening centre, nearest first.

    Parameters
    ----------
    positions : array_like, shape (blocks, dims)
        One epoch (normally the reference epoch); rows with any NaN are
        undetected blocks and are never chosen.
    block_ids : array_like of int, shape (blocks,)
    center : array_like, shape (dims,), optional
        The opening's centre. Default: the centroid of the detected blocks.
    k : int
        Region size (the study's 42). When fewer blocks are detected, all of
        them are returned.

    Returns
    -------
    ndarray of int64, shape (min(k, detected),)
        Ties in distance go to the smaller block id.

    Raises
    ------
    ValueError
        On mismatched shapes, a non-finite centre or ``k < 1``.
    """
    pos, ids = _epoch(positions, block_ids)
    if int(k) != k or k < 1:
        raise ValueError(f"k must be a positive integer, got {k!r}")
    detected = np.isfinite(pos).all(axis=1)
    pos, ids = pos[detected], ids[detected]
    if center is None:
        centre = pos.mean(axis=0) if len(pos) else np.zeros(pos.shape[1])
    else:
        centre = np.asarray(center, dtype=np.float64)
        if centre.shape != (pos.shape[1],) or not np.all(np.isfinite(centre)):
            raise ValueError(
                f"center must be {pos.shape[1]} finite coordinates, got {np.asarray(center)!r}"
            )
    distance = np.linalg.norm(pos - centre, axis=1)
    order = np.lexsort((ids, distance))[: int(k)]
    return ids[order].astype(np.int64)


def nearest_blocks(
    positions: npt.ArrayLike, center: npt.ArrayLike, k: int = 42
) -> npt.NDArray[np.float64]:
    """The ``k`` detected blocks nearest ``center``, whatever their rows: an untracked region.

    Parameters
    ----------
    positions : array_like, shape (blocks, dims)
        One epoch's slots, NaN rows for empty slots.
    center : array_like, shape (dims,)
        The opening's centre.
    k : int
        Region size; all detected blocks when fewer.

    Returns
    -------
    ndarray, shape (min(k, detected), dims)
        Sorted by distance, then by coordinates: the same array for any
        permutation of the rows, so nothing downstream can depend on the slots.
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2:
        raise ValueError(f"positions must have shape (blocks, dims), got {pos.shape}")
    if int(k) != k or k < 1:
        raise ValueError(f"k must be a positive integer, got {k!r}")
    centre = np.asarray(center, dtype=np.float64)
    if centre.shape != (pos.shape[1],) or not np.all(np.isfinite(centre)):
        raise ValueError(f"center must be {pos.shape[1]} finite coordinates, got {centre!r}")
    pos = pos[np.isfinite(pos).all(axis=1)]
    distance = np.linalg.norm(pos - centre, axis=1)
    # np.lexsort sorts by the last key first: distance, then x, then y (then z).
    order = np.lexsort((*pos.T[::-1], distance))[: int(k)]
    return pos[order]


def seen_by_reference(
    points: npt.ArrayLike,
    reference_points: npt.ArrayLike,
    center: npt.ArrayLike,
    match_radius: float,
    opening_radius: float,
) -> npt.NDArray[np.bool_]:
    """Which of an epoch's blocks lie where the reference saw rock, or in the opening.

    Without identities, an untracked site's counterpart of a tracked region
    made only of the reference's detected blocks: a block within
    ``match_radius`` of a block the reference detected, or nearer the
    opening's centre than ``opening_radius`` (rock that fell or moved into
    the opening). Left out is a block where the reference detected nothing:
    a block the reference missed, which, taken in, would close a gap of the
    reference's ring and shrink the hole against a reference that never had
    it (docs/TOPOLOGY.md).

    Parameters
    ----------
    points : array_like, shape (n, dims)
        One epoch's detected blocks.
    reference_points : array_like, shape (m, dims)
        The reference epoch's detected blocks.
    center : array_like, shape (dims,)
    match_radius : float
        Half the reference's block spacing, normally: far more than position
        noise, less than the distance to a neighbouring block.
    opening_radius : float
        The reference region's nearest block's distance from ``center``, less
        ``match_radius``, normally: inside it the reference saw no rock at all.
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64)
    ref = np.asarray(reference_points, dtype=np.float64)
    if len(pts) == 0 or len(ref) == 0:
        return np.ones(len(pts), dtype=bool)
    distance = cKDTree(ref).query(pts, distance_upper_bound=match_radius)[0]
    near = np.asarray(distance <= match_radius, dtype=bool)
    inside = np.linalg.norm(pts - np.asarray(center, dtype=np.float64), axis=1) < opening_radius
    return near | inside


def region_cloud(
    positions: npt.ArrayLike,
    block_ids: npt.ArrayLike,
    region_ids: npt.ArrayLike,
) -> tuple[npt.NDArray[np.float64], int]:
    """The region's blocks detected in one epoch, and how many region blocks are missing.

    Parameters
    ----------
    positions : array_like, shape (blocks, dims)
        One epoch, NaN rows for undetected blocks.
    block_ids : array_like of int, shape (blocks,)
        Unique ids of the rows of ``positions``.
    region_ids : array_like of int
        The region, from :func:`select_region`.

    Returns
    -------
    cloud : ndarray, shape (m, dims)
        Positions of the detected region blocks, in ``region_ids`` order.
    missing : int
        Region blocks absent from ``block_ids`` or NaN in this epoch
        (``len(region_ids) - m``).
    """
    pos, ids = _epoch(positions, block_ids)
    wanted = np.asarray(region_ids, dtype=np.int64).ravel()
    order = np.argsort(ids, kind="stable")
    sorted_ids = ids[order]
    if np.any(sorted_ids[1:] == sorted_ids[:-1]):
        raise ValueError("block_ids must be unique")
    slot = np.searchsorted(sorted_ids, wanted).clip(max=max(len(ids) - 1, 0))
    present = (sorted_ids[slot] == wanted) if len(ids) else np.zeros(len(wanted), dtype=bool)
    rows = order[slot[present]]
    cloud = pos[rows]
    cloud = cloud[np.isfinite(cloud).all(axis=1)]
    return cloud, int(len(wanted) - len(cloud))


def _epoch(
    positions: npt.ArrayLike, block_ids: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    pos = np.asarray(positions, dtype=np.float64)
    ids = np.asarray(block_ids)
    if pos.ndim != 2:
        raise ValueError(f"positions must have shape (blocks, dims), got {pos.shape}")
    if ids.shape != (len(pos),):
        raise ValueError(f"block_ids must have shape ({len(pos)},), got {ids.shape}")
    if ids.size and ids.dtype.kind not in "iu":
        raise ValueError(f"block_ids must be integers, got {ids.dtype}")
    return pos, ids.astype(np.int64)
