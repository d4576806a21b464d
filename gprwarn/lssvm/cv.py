"""Hyperparameter selection from closed-form leave-one-out residuals (like ``RidgeCV``).

For each kernel width the kernel matrix is built and reduced to tridiagonal form once
(:func:`gprwarn.lssvm._base.loo_path`); every ``gamma`` of the grid then costs
O(n^2), and no model is refitted until the chosen one, whose leave-one-out
residuals are those of the path. The selection is exact leave-one-out (not
k-fold), on the exact LS-SVM. With ``n_components`` the fixed-size LS-SVM is
searched instead: per width one Nystroem map and one m x m eigendecomposition
(:func:`gprwarn.lssvm._base.loo_path_fixed_size`), then O(n m) per ``gamma``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
from sklearn.metrics.pairwise import euclidean_distances
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import validate_data

from gprwarn.lssvm._base import (
    FloatArray,
    check_n_components,
    default_sigma,
    kernel_matrix,
    loo_path,
    loo_path_fixed_size,
    nystroem_map,
    rbf_from_squared_distances,
    standardization,
)
from gprwarn.lssvm.classifier import LSSVMClassifier, code_targets
from gprwarn.lssvm.regressor import LSSVMRegressor

#: default regularisation grid: 1e-2 ... 1e6, half a decade apart
DEFAULT_GAMMAS: tuple[float, ...] = tuple(float(g) for g in np.logspace(-2, 6, 17))
#: default RBF widths, as multiples of sqrt(n_features) (standardised inputs)
DEFAULT_SIGMA_FACTORS: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0, 4.0)


class _SelectorMixin:
    """The parameters, the grid, the leave-one-out path and the final refit of both
    CV estimators. Listed first among their bases, so its ``__init__`` is the one
    scikit-learn reads their parameters from."""

    def __init__(
        self,
        gammas: Sequence[float] = DEFAULT_GAMMAS,
        sigmas: Sequence[float] | None = None,
        kernel: str | Callable[..., Any] = "rbf",
        degree: int = 3,
        coef0: float = 1.0,
        kernel_params: dict[str, Any] | None = None,
        standardize: bool = True,
        n_components: int | None = None,
        random_state: int | None = None,
    ) -> None:
        self.gammas = gammas
        self.sigmas = sigmas
        self.kernel = kernel
        self.degree = degree
        self.coef0 = coef0
        self.kernel_params = kernel_params
        self.standardize = standardize
        self.n_components = n_components
        self.random_state = random_state

    if TYPE_CHECKING:
        # Provided by sklearn.base.BaseEstimator, which every class using this mixin has.
        def get_params(self, deep: bool = True) -> dict[str, Any]: ...

    def _grid(self, n_features: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        gammas = np.asarray(self.gammas, dtype=np.float64).ravel()
        if gammas.size == 0 or not np.all(np.isfinite(gammas) & (gammas > 0)):
            raise ValueError(
                f"gammas must be a non-empty sequence of numbers > 0, got {self.gammas!r}"
            )
        if self.kernel != "rbf":
            return gammas, np.array([default_sigma(n_features)])
        if self.sigmas is None:
            sigmas = default_sigma(n_features) * np.asarray(DEFAULT_SIGMA_FACTORS)
        else:
            sigmas = np.asarray(self.sigmas, dtype=np.float64).ravel()
        if sigmas.size == 0 or not np.all(np.isfinite(sigmas) & (sigmas > 0)):
            raise ValueError(
                f"sigmas must be a non-empty sequence of numbers > 0, got {self.sigmas!r}"
            )
        return gammas, sigmas

    def _loo_grid(
        self, X: npt.NDArray[np.float64], Y: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Leave-one-out residuals, shape ``(n_sigmas, n_gammas, n, m)``, and the grid."""
        check_n_components(self.n_components)
        gammas, sigmas = self._grid(X.shape[1])
        mean, scale = standardization(X, self.standardize)
        Xs = np.ascontiguousarray((X - mean) / scale)
        fixed_size = self.n_components is not None and self.n_components < len(X)
        # The widths share the squared distances of an RBF kernel.
        distances = (
            euclidean_distances(Xs, squared=True)
            if self.kernel == "rbf" and not fixed_size and len(sigmas) > 1
            else None
        )
        out = np.empty((len(sigmas), len(gammas), *Y.shape))
        for w, sigma in enumerate(sigmas):
            options = {
                "sigma": sigma,
                "degree": self.degree,
                "coef0": self.coef0,
                "kernel_params": self.kernel_params,
            }
            if fixed_size:
                assert self.n_components is not None  # fixed_size says it is an int
                nys = nystroem_map(
                    Xs,
                    self.kernel,
                    n_components=int(self.n_components),
                    random_state=self.random_state,
                    **options,
                )
                out[w] = loo_path_fixed_size(nys.transform(Xs), Y, gammas)
                continue
            if distances is not None:
                last = w == len(sigmas) - 1
                K = rbf_from_squared_distances(distances if last else distances.copy(), sigma)
            else:
                K = kernel_matrix(Xs, Xs, self.kernel, **options)
            out[w] = loo_path(K, Y, gammas, overwrite_k=True)
        return out, gammas, sigmas

    def _refit(
        self,
        estimator: type,
        X: Any,
        y: Any,
        gamma: float,
        sigma: float,
        loo_residuals: npt.NDArray[np.float64],
    ) -> None:
        """Fit ``estimator`` at the chosen point and take its fitted attributes.

        The leave-one-out residuals are the path's (``loo_residuals``, in the
        estimator's units and shape), so the refit skips its own.
        """
        # Every selector parameter but the grid is the estimator's own parameter.
        shared = {k: v for k, v in self.get_params().items() if k not in ("gammas", "sigmas")}
        final = estimator(gamma=float(gamma), sigma=float(sigma), compute_loo=False, **shared)
        final.fit(X, y)
        for name, value in vars(final).items():
            if name.endswith("_") and name not in ("n_features_in_", "feature_names_in_"):
                setattr(self, name, value)
        self.gamma_ = float(gamma)
        self.loo_residuals_ = loo_residuals


class LSSVMRegressorCV(_SelectorMixin, LSSVMRegressor):
    """LS-SVM regression with ``(gamma, sigma)`` chosen by closed-form leave-one-out.

    The score of a grid point is the mean squared leave-one-out residual
    (over samples and outputs, in standardised target units); the best point
    is refitted with :class:`~gprwarn.lssvm.LSSVMRegressor`.

    Parameters
    ----------
    gammas : sequence of float, default=DEFAULT_GAMMAS (1e-2 ... 1e6, 17 values)
        Regularisation values to try.
    sigmas : sequence of float or None, default=None
        RBF widths to try (standardised units); None means
        ``sqrt(n_features) * (0.25, 0.5, 1, 2, 4)``. Ignored for other kernels.
    kernel, degree, coef0, kernel_params, standardize
        As for :class:`~gprwarn.lssvm.LSSVMRegressor`.
    n_components : int or None, default=None
        None: search the exact LS-SVM. An int ``m < n_samples``: search the
        fixed-size LS-SVM on ``m`` Nystroem landmarks (the same landmarks for
        every width), scored by the leave-one-out residuals of its primal
        problem with the landmarks held fixed.
    random_state : int or None, default=None
        Seed of the Nystroem landmark choice.

    Attributes
    ----------
    gamma_, sigma_ : float
        The chosen hyperparameters.
    loo_scores_ : ndarray of shape (n_sigmas, n_gammas)
        Mean squared leave-one-out residual of every grid point (target units).
    best_score_ : float
        The smallest of them.
    loo_residuals_ : ndarray of shape (n_samples,) or (n_samples, n_outputs)
        The chosen point's leave-one-out residuals (from the path, not recomputed).
    dual_coef_, intercept_, X_fit_, x_mean_, x_scale_, jitter_
        Those of the model refitted at the chosen point.
    """

    def fit(self, X: npt.ArrayLike, y: npt.ArrayLike) -> LSSVMRegressorCV:
        """Choose ``(gamma, sigma)`` on the grid, then fit the chosen model; returns self."""
        X_valid: FloatArray
        X_valid, y_valid = validate_data(
            self, X, y, dtype=np.float64, multi_output=True, y_numeric=True
        )
        Y = np.asarray(y_valid, dtype=np.float64).reshape(len(X_valid), -1)
        y_scale = Y.std(axis=0)
        y_scale[~(y_scale > np.finfo(np.float64).tiny * 1e3)] = 1.0
        residuals, gammas, sigmas = self._loo_grid(X_valid, (Y - Y.mean(axis=0)) / y_scale)
        scores = np.mean(residuals**2, axis=(2, 3))
        w, g = np.unravel_index(np.argmin(scores), scores.shape)
        self.loo_scores_ = np.mean((residuals * y_scale) ** 2, axis=(2, 3))
        self.best_score_ = float(self.loo_scores_[w, g])
        loo = residuals[w, g] * y_scale
        self._refit(
            LSSVMRegressor,
            X_valid,
            y_valid,
            float(gammas[g]),
            float(sigmas[w]),
            loo[:, 0] if y_valid.ndim == 1 else loo,
        )
        return self


class LSSVMClassifierCV(_SelectorMixin, LSSVMClassifier):
    """LS-SVM classification with ``(gamma, sigma)`` chosen by closed-form leave-one-out.

    The score of a grid point is its leave-one-out error rate (the class
    predicted from the leave-one-out decision values ``coded target -
    residual``); ties, frequent with few samples, go to the smaller mean
    squared leave-one-out residual of the +-1 coded targets.

    Parameters
    ----------
    gammas, sigmas, kernel, degree, coef0, kernel_params, standardize, n_components, random_state
        As for :class:`LSSVMRegressorCV`.

    Attributes
    ----------
    gamma_, sigma_ : float
    loo_scores_ : ndarray of shape (n_sigmas, n_gammas)
        Leave-one-out error rate of every grid point.
    best_score_ : float
    loo_residuals_ : ndarray of shape (n_samples,) or (n_samples, n_classes)
        The chosen point's leave-one-out residuals of the +-1 coded targets (from the path).
    classes_, dual_coef_, intercept_, X_fit_, x_mean_, x_scale_, jitter_
        Those of the model refitted at the chosen point.
    """

    def fit(self, X: npt.ArrayLike, y: npt.ArrayLike) -> LSSVMClassifierCV:
        """Choose ``(gamma, sigma)`` on the grid, then fit the chosen model; returns self."""
        X_valid: FloatArray
        X_valid, y_valid = validate_data(self, X, y, dtype=np.float64)
        check_classification_targets(y_valid)
        classes = np.unique(y_valid)
        if len(classes) < 2:
            raise ValueError(
                "LSSVMClassifierCV needs samples of at least 2 classes; "
                f"got 1 class: {classes[0]!r}"
            )
        Y = code_targets(y_valid, classes)
        residuals, gammas, sigmas = self._loo_grid(X_valid, Y)
        decisions = Y - residuals
        if len(classes) == 2:
            wrong = (decisions[..., 0] > 0) != (Y[:, 0] > 0)
        else:
            wrong = np.argmax(decisions, axis=-1) != np.argmax(Y, axis=-1)
        error = wrong.mean(axis=-1)
        mse = np.mean(residuals**2, axis=(2, 3))
        order = np.lexsort((mse.ravel(), error.ravel()))
        w, g = np.unravel_index(order[0], error.shape)
        self.loo_scores_ = error
        self.best_score_ = float(error[w, g])
        loo = residuals[w, g]
        self._refit(
            LSSVMClassifier,
            X_valid,
            y_valid,
            float(gammas[g]),
            float(sigmas[w]),
            loo[:, 0] if len(classes) == 2 else loo,
        )
        return self


def grouped_cv_errors(
    X: npt.ArrayLike,
    y: npt.ArrayLike,
    groups: npt.ArrayLike,
    *,
    gammas: Sequence[float],
    sigmas: Sequence[float],
    n_splits: int = 8,
    standardize: bool = True,
) -> npt.NDArray[np.float64]:
    """Grouped k-fold error rate of the RBF LS-SVM classifier at every grid point.

    Leave-one-out lets correlated samples leak: the epochs of one blast
    sequence are alike, so a model that saw its neighbours in time predicts
    an epoch well and the chosen point is too flexible for a new site. Here
    the samples of a group are held out together (``sklearn``'s
    ``GroupKFold``). Each fold's training part is standardised on its own,
    as :class:`~gprwarn.lssvm.LSSVMClassifier` would; per fold and width one
    eigendecomposition of the kernel, then every ``gamma`` costs O(n^2).

    Parameters
    ----------
    X : array-like of shape (n_samples, n_features)
    y : array-like of shape (n_samples,)
    groups : array-like of shape (n_samples,)
        The group of every sample (a blast sequence).
    gammas, sigmas : sequence of float
        The grid.
    n_splits : int
        Folds; at most the number of groups.

    Returns
    -------
    ndarray of shape (n_sigmas, n_gammas)
        The share of samples misclassified when their group was held out:
        the same decisions as refitting ``LSSVMClassifier(gamma, sigma)`` on
        every fold (``tests/test_lssvm.py`` checks it against that).
    """
    from sklearn.model_selection import GroupKFold

    X_valid = np.asarray(X, dtype=np.float64)
    y_valid = np.asarray(y)
    classes = np.unique(y_valid)
    Y = code_targets(y_valid, classes)
    gamma_grid = np.asarray(gammas, dtype=np.float64)
    wrong = np.zeros((len(sigmas), len(gamma_grid)))
    splitter = GroupKFold(n_splits=min(n_splits, len(np.unique(groups))))
    for fit_idx, held_idx in splitter.split(X_valid, y_valid, groups):
        mean, scale = standardization(X_valid[fit_idx], standardize)
        fit = (X_valid[fit_idx] - mean) / scale
        held = (X_valid[held_idx] - mean) / scale
        fit_distances = euclidean_distances(fit, squared=True)
        held_distances = euclidean_distances(held, fit, squared=True)
        # A class absent from the training part is a column of -1: its decision stays low.
        Y_fit = Y[fit_idx]
        for w, sigma in enumerate(sigmas):
            K = rbf_from_squared_distances(fit_distances.copy(), float(sigma))
            eigenvalues, V = np.linalg.eigh(K)
            eigenvalues = np.clip(eigenvalues, 0.0, None)  # K is PSD; rounding is not
            K_held = rbf_from_squared_distances(held_distances.copy(), float(sigma))
            projected = V.T @ np.column_stack([np.ones(len(fit_idx)), Y_fit])
            for g, gamma in enumerate(gamma_grid):
                # (K + I/gamma)^-1 [1, Y] through the eigenbasis; then the bordered system.
                solved = V @ (projected / (eigenvalues + 1.0 / gamma)[:, None])
                nu, v = solved[:, 0], solved[:, 1:]
                b = v.sum(axis=0) / nu.sum()
                alpha = v - np.outer(nu, b)
                decisions = K_held @ alpha + b
                if len(classes) == 2:
                    predicted = (decisions[:, 0] > 0).astype(int)
                else:
                    predicted = np.argmax(decisions, axis=1)
                wrong[w, g] += np.sum(classes[predicted] != y_valid[held_idx])
    return wrong / len(y_valid)
