"""The noise band: what measurement noise alone does to a region's longest H1 bar.

Monte-Carlo: the reference region is perturbed by the survey's position
uncertainty and its barcode recomputed (docs/MONITORING.md gives the reasons).
The result, a :class:`~gprwarn.core.state.NoiseBand`, is stored with the site;
the rules only read it.
"""

from __future__ import annotations

import math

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
