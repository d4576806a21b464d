"""The noise band: what measurement noise alone does to a region's longest H1 bar.

Monte-Carlo: the reference region is perturbed by the survey's position
uncertainty and its barcode recomputed (docs/MONITORING.md gives the reasons).
The result, a :class:`~gprwarn.core.state.NoiseBand`, is stored with the site;
the rules only read it.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from gprwarn.core.state import NoiseBand
from gprwarn.topology import barcodes, features


def _noise_samples(
    cloud: npt.NDArray[np.float64], sigma: float, samples: int, seed: int
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Relative drops of the longest H1 bar and H1 counts of perturbed copies of ``cloud``."""
    cloud = np.asarray(cloud, dtype=np.float64)
    length = features(barcodes(cloud, maxdim=1))["h1_longest_length"]
    rng = np.random.default_rng(seed)
    drops = np.empty(samples)
    counts = np.empty(samples)
    for k in range(samples):
        noisy = cloud + rng.normal(0.0, math.sqrt(2.0) * sigma, size=cloud.shape)
        f = features(barcodes(noisy, maxdim=1))
        drops[k] = (length - f["h1_longest_length"]) / length
        counts[k] = f["h1_count"]
    return drops, counts


def estimate_drop_std(
    cloud: npt.NDArray[np.float64], sigma: float, *, samples: int = 32, seed: int = 0
) -> float:
    """Standard deviation of the noise band's relative drop on ``cloud`` alone.

    What :func:`estimate_noise_band` measures as ``drop_std``, for the region
    blocks an epoch detected; fewer samples (the epoch's ingest pays for them,
    about 1.3 ms each on 40 blocks), which :func:`drop_band` only ever uses to
    widen the site's band, never to narrow it.
    """
    drops, _ = _noise_samples(cloud, sigma, samples, seed)
    return float(drops.std(ddof=1)) if samples > 1 else 0.0


def estimate_noise_band(
    cloud: npt.NDArray[np.float64],
    sigma: float,
    *,
    band_z: float = 4.0,
    samples: int = 64,
    seed: int = 0,
) -> NoiseBand:
    """What measurement noise of ``sigma`` alone does to the region's longest H1 bar.

    Each sample adds independent Gaussian noise of standard deviation
    ``sqrt(2) * sigma`` to every coordinate of the (measured) reference cloud:
    the difference between two independent measurements of the same rock, each
    of uncertainty ``sigma``, has that spread, so the samples' spread is the
    spread of a later epoch's drop *including* the unknown error of the
    reference itself. The band is ``0 +- band_z`` standard deviations of the
    samples' relative drop. It is centred on 0, not on the samples' mean: the
    longest bar's death is a minimum over near-equal edge lengths, so adding
    noise on top of an already noisy cloud shortens it on average (the mean is
    kept as ``drop_mean`` for information), while two epochs measured with the
    same noise have no such offset between them on average.

    Parameters
    ----------
    cloud
        The reference region's detected block positions, shape (m, dims).
    sigma
        The reference's position uncertainty (m).
    samples
        Number of perturbations; the seed is fixed, so the band is reproducible.
    """
    drops, counts = _noise_samples(cloud, sigma, samples, seed)
    return _band(drops, counts, sigma, band_z)


def _band(
    drops: npt.NDArray[np.float64], counts: npt.NDArray[np.float64], sigma: float, band_z: float
) -> NoiseBand:
    samples = len(drops)
    mean, std = float(drops.mean()), float(drops.std(ddof=1)) if samples > 1 else 0.0
    count_mean = float(counts.mean())
    count_std = float(counts.std(ddof=1)) if samples > 1 else 0.0
    return NoiseBand(
        sigma=float(sigma),
        drop_mean=mean,
        drop_std=std,
        drop_low=-band_z * std,
        drop_high=band_z * std,
        count_mean=count_mean,
        count_std=count_std,
        count_high=max(count_mean + band_z * count_std, float(counts.max())),
        samples=int(samples),
    )


def hole_death(cloud: npt.NDArray[np.float64]) -> tuple[float, float]:
    """The longest H1 bar's death and the number of H1 bars of ``cloud`` (0, 0 without a bar)."""
    f = features(barcodes(cloud, maxdim=1))
    length = f["h1_longest_length"]
    if not math.isfinite(length):
        return 0.0, float(f["h1_count"])
    return float(f["h1_longest_birth"] + length), float(f["h1_count"])


def _canonical(points: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The points sorted by their coordinates, first to last."""
    return points[np.lexsort(points.T[::-1])]


def estimate_untracked_band(
    positions: npt.NDArray[np.float64],
    region_of: Callable[[npt.NDArray[np.float64]], npt.NDArray[np.float64]],
    sigma: float,
    *,
    band_z: float = 4.0,
    samples: int = 64,
    seed: int = 0,
) -> NoiseBand:
    """The noise band of an untracked site: its region chosen again in every perturbed copy.

    As :func:`estimate_noise_band`, with two differences that follow from
    having no block identities. Every detected block of the reference epoch
    is perturbed (not only the region's), and each perturbed copy's region
    is chosen again by ``region_of``, the choice ingest makes of every
    epoch's region: a block near the region's edge that noise moves in or
    out is in the band. The measure is the one an untracked site's drop is
    read on, the longest H1 bar's death (:func:`gprwarn.core.hole_measure`).

    Parameters
    ----------
    positions
        The reference epoch's slots, shape (blocks, dims), NaN rows empty.
    region_of
        An epoch's detected blocks -> its region.
    sigma
        The reference's position uncertainty (m).
    """
    # In a canonical order, so the draws, and the band, depend on the blocks, not on the
    # slots an untracked file happened to deal them into.
    detected = _canonical(positions[np.isfinite(positions).all(axis=1)])
    death, _ = hole_death(region_of(detected))
    rng = np.random.default_rng(seed)
    drops = np.empty(samples)
    counts = np.empty(samples)
    for j in range(samples):
        noisy = detected + rng.normal(0.0, math.sqrt(2.0) * sigma, size=detected.shape)
        value, counts[j] = hole_death(region_of(noisy))
        drops[j] = (death - value) / death
    return _band(drops, counts, sigma, band_z)
