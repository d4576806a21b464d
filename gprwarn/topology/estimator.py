"""The fourteen features as a scikit-learn transformer: the thin class over ``features``.

Kept apart from :mod:`gprwarn.topology.features` so that importing the
feature names does not import scikit-learn.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.exceptions import NotFittedError

from gprwarn.topology.barcodes import barcodes
from gprwarn.topology.features import (
    FEATURE_NAMES,
    FILTER_VALUE_SPACINGS,
    LONG_THRESHOLD_SPACINGS,
    features,
    spacing,
)

__all__ = ["BarcodeFeatures"]


class BarcodeFeatures(TransformerMixin, BaseEstimator):
    """The fourteen features as a scikit-learn transformer of block clouds.

    A thin layer over :func:`gprwarn.topology.barcodes` and :func:`features`:
    ``fit`` fixes the length thresholds on reference clouds (the median of
    their spacings, unless given), ``transform`` maps each cloud to its row of
    :data:`FEATURE_NAMES`.

    Parameters
    ----------
    long_threshold, filter_value : float, optional
        As in :func:`features`; by default 1.5 and 0.5 times the fitted spacing.

    Attributes
    ----------
    spacing_ : float
        Median spacing of the clouds given to ``fit``.
    long_threshold_, filter_value_ : float
        The thresholds ``transform`` uses.
    feature_names_out_ : ndarray of str
    """

    def __init__(self, long_threshold: float | None = None, filter_value: float | None = None):
        self.long_threshold = long_threshold
        self.filter_value = filter_value

    def fit(self, X: Sequence[npt.ArrayLike], y: None = None) -> BarcodeFeatures:
        """Fix the thresholds on reference clouds ``X`` (a sequence of ``(n_i, d)`` arrays)."""
        if len(X) == 0:
            raise ValueError("fit needs at least one reference cloud")
        self.spacing_ = float(np.nanmedian([spacing(barcodes(c, maxdim=0)[0]) for c in X]))
        self.long_threshold_ = (
            LONG_THRESHOLD_SPACINGS * self.spacing_
            if self.long_threshold is None
            else float(self.long_threshold)
        )
        self.filter_value_ = (
            FILTER_VALUE_SPACINGS * self.spacing_
            if self.filter_value is None
            else float(self.filter_value)
        )
        self.feature_names_out_ = np.asarray(FEATURE_NAMES, dtype=object)
        return self

    def transform(self, X: Sequence[npt.ArrayLike]) -> npt.NDArray[np.float64]:
        """Feature rows of clouds ``X``, shape ``(len(X), 14)``."""
        if not hasattr(self, "long_threshold_"):
            raise NotFittedError("BarcodeFeatures is not fitted yet; call fit first")
        rows = []
        for cloud in X:
            values = features(
                barcodes(cloud),
                long_threshold=self.long_threshold_,
                filter_value=self.filter_value_,
            )
            rows.append([values[name] for name in FEATURE_NAMES])
        return np.asarray(rows, dtype=np.float64).reshape(len(rows), len(FEATURE_NAMES))

    def get_feature_names_out(self, input_features: None = None) -> npt.NDArray[np.object_]:
        return np.asarray(FEATURE_NAMES, dtype=object)
