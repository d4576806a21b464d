"""The fourteen barcode features of the study's Table 1, with explicit, scale-aware thresholds.

Conventions (docs/TOPOLOGY.md argues each one):

- **Spacing.** ``spacing`` is the median length of the positive finite H0 bars:
  the typical nearest-neighbour distance between blocks (about 5 m in the
  study's mosaic). Both thresholds default to multiples of it, so scaling the
  cloud scales every length feature and leaves every count unchanged.
- **Long H1 bars (features 9, 10).** A bar is long when its length exceeds
  ``long_threshold``, by default ``1.5 * spacing`` (the study's "longer than
  1.5 times", read as 1.5 block spacings).
- **Filtered H1 bars (features 11, 12).** A bar passes the filter when its
  length exceeds ``filter_value``, by default ``0.5 * spacing``: above the
  ``(sqrt(2) - 1) * spacing`` bar that every cell of an intact square lattice
  of blocks makes, so an undisturbed mosaic adds nothing to 11 and 12.
- **Infinite bars.** An infinite bar is counted as reaching the maximum
  filtration value ``filtration_max``, by default the largest finite death in
  any given diagram (beyond it the barcodes do not change). Features 1 and 2
  and the ranking of features 3 and 4 use that truncated length; features 5
  and 6 leave infinite bars out, as the study says.
- **No qualifying bar.** A length, sum or mean of lengths over no bar is 0.0
  (an absent bar has no length); a birth or midpoint of no bar (features 7, 9,
  10) is NaN, since no value of it would be honest.
- **Duplicate blocks** give zero-length H0 bars (see ``barcodes``); they count
  in features 6 and 13 like any other block.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

# The names live in a module without numpy, so that status can name the columns.
from gprwarn.feature_names import EXTRA_NAMES, FEATURE_NAMES

#: Default thresholds, in units of the block spacing.
LONG_THRESHOLD_SPACINGS = 1.5
FILTER_VALUE_SPACINGS = 0.5

__all__ = [
    "EXTRA_NAMES",
    "FEATURE_NAMES",
    "FILTER_VALUE_SPACINGS",
    "LONG_THRESHOLD_SPACINGS",
    "features",
    "spacing",
]


def spacing(h0: npt.ArrayLike) -> float:
    """The typical block spacing: the median length of the positive finite H0 bars.

    Parameters
    ----------
    h0 : array_like, shape (k, 2)
        An H0 diagram.

    Returns
    -------
    float
        NaN when no positive finite H0 bar exists (fewer than two distinct blocks).
    """
    lengths = _lengths(_diagram(h0, "H0"))
    lengths = lengths[np.isfinite(lengths) & (lengths > 0)]
    return float(np.median(lengths)) if lengths.size else float("nan")


def features(
    diagrams: Sequence[npt.ArrayLike],
    *,
    long_threshold: float | None = None,
    filter_value: float | None = None,
    filtration_max: float | None = None,
) -> dict[str, float]:
    """The fourteen barcode features of a cloud's H0 and H1 diagrams.

    Parameters
    ----------
    diagrams : sequence of array_like
        ``[H0, H1, ...]`` as returned by :func:`gprwarn.topology.barcodes`, each
        ``(k, 2)`` rows of (birth, death). Higher dimensions are ignored.
    long_threshold : float, optional
        H1 bars longer than this enter features 9 and 10. Default
        ``1.5 * spacing``.
    filter_value : float, optional
        H1 bars longer than this enter features 11 and 12. Default
        ``0.5 * spacing``.
    filtration_max : float, optional
        The length at which infinite bars are cut. Default: the largest
        finite death in ``diagrams`` (0.0 if there is none).

    Returns
    -------
    dict
        The keys of :data:`FEATURE_NAMES` in order, then :data:`EXTRA_NAMES`.
        Counts are floats too, so that the dict is one feature vector.

    Raises
    ------
    ValueError
        If fewer than two diagrams are given, a diagram is not ``(k, 2)``, or
        a threshold is negative or not finite.
    """
    if len(diagrams) < 2:
        raise ValueError(f"features need the H0 and H1 diagrams, got {len(diagrams)} diagram(s)")
    h0 = _diagram(diagrams[0], "H0")
    h1 = _diagram(diagrams[1], "H1")

    if filtration_max is None:
        finite = np.concatenate([h0[np.isfinite(h0[:, 1]), 1], h1[np.isfinite(h1[:, 1]), 1]])
        filtration_max = float(finite.max()) if finite.size else 0.0
    filtration_max = _threshold(filtration_max, "filtration_max")
    scale = spacing(h0)
    if long_threshold is None:
        long_threshold = LONG_THRESHOLD_SPACINGS * scale
    if filter_value is None:
        filter_value = FILTER_VALUE_SPACINGS * scale
    # With no spacing (a single block) there is no scale; no H1 bar exists then either.
    long_threshold = _threshold(long_threshold, "long_threshold", allow_nan=True)
    filter_value = _threshold(filter_value, "filter_value", allow_nan=True)

    len0 = _lengths(h0, filtration_max)
    len1 = _lengths(h1, filtration_max)
    finite0 = np.isfinite(h0[:, 1])
    ranked0 = np.sort(len0)[::-1]

    out: dict[str, float] = {}
    out["h0_length_sum"] = float(len0.sum())
    out["h1_length_sum"] = float(len1.sum())
    out["h0_second_longest"] = float(ranked0[1]) if len0.size > 1 else 0.0
    out["h0_third_longest"] = float(ranked0[2]) if len0.size > 2 else 0.0
    out["h0_finite_length_sum"] = float(len0[finite0].sum())
    out["h0_finite_length_mean"] = float(len0[finite0].mean()) if finite0.any() else 0.0
    if len1.size:
        # Ties in length go to the earliest birth, so the choice does not depend on row order.
        longest = np.lexsort((h1[:, 0], -len1))[0]
        out["h1_longest_birth"] = float(h1[longest, 0])
        out["h1_longest_length"] = float(len1[longest])
    else:
        out["h1_longest_birth"] = float("nan")
        out["h1_longest_length"] = 0.0
    long = len1 > long_threshold
    if long.any():
        death = np.minimum(h1[long, 1], filtration_max)
        out["h1_min_birth_long"] = float(h1[long, 0].min())
        out["h1_mean_midpoint_long"] = float(np.mean((h1[long, 0] + death) / 2))
    else:
        out["h1_min_birth_long"] = float("nan")
        out["h1_mean_midpoint_long"] = float("nan")
    passed = len1 > filter_value
    out["h1_length_sum_over_filter"] = float(len1[passed].sum())
    out["h1_length_mean_over_filter"] = float(len1[passed].mean()) if passed.any() else 0.0
    out["h0_count"] = float(len(h0))
    out["h1_count"] = float(len(h1))

    out["spacing"] = scale
    out["long_threshold"] = float(long_threshold)
    out["filter_value"] = float(filter_value)
    out["filtration_max"] = filtration_max
    return out


def _diagram(values: npt.ArrayLike, name: str) -> npt.NDArray[np.float64]:
    dgm = np.asarray(values, dtype=np.float64)
    if dgm.size == 0:
        return np.empty((0, 2))
    if dgm.ndim != 2 or dgm.shape[1] != 2:
        raise ValueError(f"{name} diagram must have shape (k, 2), got {dgm.shape}")
    if np.isnan(dgm).any() or np.isinf(dgm[:, 0]).any() or (dgm[:, 1] < dgm[:, 0]).any():
        raise ValueError(f"{name} diagram rows must be finite births with deaths >= births")
    return dgm


def _lengths(
    dgm: npt.NDArray[np.float64], filtration_max: float = np.inf
) -> npt.NDArray[np.float64]:
    return np.maximum(np.minimum(dgm[:, 1], filtration_max) - dgm[:, 0], 0.0)


def _threshold(value: float, name: str, allow_nan: bool = False) -> float:
    value = float(value)
    if np.isnan(value) and allow_nan:
        return value
    if not np.isfinite(value) or value < 0:
        raise ValueError(f"{name} must be finite and >= 0, got {value}")
    return value
