"""LS-SVM regression (Suykens), single- and multi-output."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.utils.validation import check_is_fitted, validate_data

from gprwarn.lssvm._base import FloatArray, LSSVMBase


class LSSVMRegressor(RegressorMixin, LSSVMBase, BaseEstimator):
    """Least-squares support vector machine regression with a bias term.

    Solves Suykens' bordered system through one Cholesky factor of
    ``K + I/gamma`` (see :mod:`gprwarn.lssvm._base` for the numerics and the
    jitter policy). Inputs are standardised inside the estimator (per-feature
    mean 0, standard deviation 1) and targets centred and scaled, both undone
    in the fitted attributes, so offsets such as 1e6 m do not cost accuracy.
    All computation is float64, whatever the input dtype.

    Parameters
    ----------
    gamma : float, default=10.0
        Regularisation: the weight of the squared errors; ``1/gamma`` is the
        ridge added to the kernel matrix. Any value in (0, inf).
    kernel : {"rbf", "linear", "poly"} or callable, default="rbf"
        ``rbf``: ``exp(-|x - z|^2 / (2 sigma^2))``; ``linear``: ``x'z``;
        ``poly``: ``(x'z / d + coef0)^degree``; a callable ``k(x, z)`` on two
        1-D samples (called through :func:`sklearn.metrics.pairwise.pairwise_kernels`,
        so pairwise and slow).
    sigma : float or None, default=None
        RBF width in standardised units; None means ``sqrt(n_features)``.
    degree : int, default=3
        Degree of the ``poly`` kernel.
    coef0 : float, default=1.0
        Constant of the ``poly`` kernel.
    kernel_params : dict or None, default=None
        Keyword arguments of a callable kernel.
    standardize : bool, default=True
        Standardise the inputs before the kernel (the kernel then sees
        standardised inputs, a callable one included).
    n_components : int or None, default=None
        None: the exact LS-SVM. An int ``m < n_samples``: the fixed-size LS-SVM,
        solved in the primal on ``m`` Nystroem features
        (:class:`sklearn.kernel_approximation.Nystroem`), O(n m^2) instead of
        O(n^3). ``m >= n_samples`` falls back to the exact solution.
    random_state : int or None, default=None
        Seed of the Nystroem landmark choice.
    compute_loo : bool, default=False
        Also compute ``loo_residuals_``. For the exact model that costs another
        n^3/3 flops (the inverse of the triangular factor), about as much as the
        fit itself, so it is asked for, as ``RidgeCV``'s ``store_cv_results``
        is; :class:`~gprwarn.lssvm.LSSVMRegressorCV` always sets them.

    Attributes
    ----------
    dual_coef_ : ndarray of shape (n_basis,) or (n_basis, n_outputs)
        ``alpha`` in target units; ``n_basis`` is ``n_samples`` (exact) or
        ``n_components`` (fixed-size).
    intercept_ : float or ndarray of shape (n_outputs,)
        The bias ``b``.
    X_fit_ : ndarray of shape (n_basis, n_features_in_)
        Standardised training inputs (exact) or Nystroem landmarks.
    x_mean_, x_scale_ : ndarray of shape (n_features_in_,)
        Standardisation of the inputs.
    sigma_ : float
        RBF width used.
    loo_residuals_ : ndarray of shape (n_samples,) or (n_samples, n_outputs)
        Closed-form leave-one-out residuals ``y_i - f^(-i)(x_i)``, with the
        input standardisation held fixed; for the fixed-size model, those of
        the primal problem with the landmarks fixed. Only with ``compute_loo``.
    jitter_ : float
        Diagonal jitter that the factorisation needed (0.0 normally).
    n_features_in_ : int
    feature_names_in_ : ndarray of str (only when X has feature names)
    """

    def fit(self, X: npt.ArrayLike, y: npt.ArrayLike) -> LSSVMRegressor:
        """Fit the model.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
        y : array-like of shape (n_samples,) or (n_samples, n_outputs)

        Returns
        -------
        self
        """
        X_valid: FloatArray
        X_valid, y_valid = validate_data(
            self, X, y, dtype=np.float64, multi_output=True, y_numeric=True
        )
        y_arr = np.asarray(y_valid, dtype=np.float64)
        Y = y_arr.reshape(y_arr.shape[0], -1)
        self.y_mean_ = Y.mean(axis=0)
        scale = Y.std(axis=0)
        # Constant targets: alpha = 0, b = the constant; scale 1 avoids 0/0.
        scale[~(scale > np.finfo(np.float64).tiny * 1e3)] = 1.0
        self.y_scale_ = scale
        self._fit_coded(X_valid, (Y - self.y_mean_) / self.y_scale_)
        dual = self._alpha * self.y_scale_
        b = self._b * self.y_scale_ + self.y_mean_
        one = y_arr.ndim == 1
        self.dual_coef_ = dual[:, 0] if one else dual
        self.intercept_ = float(b[0]) if one else b
        self.__dict__.pop("loo_residuals_", None)  # a refit without LOO must not keep stale ones
        if self._loo is not None:
            loo = self._loo * self.y_scale_
            self.loo_residuals_ = loo[:, 0] if one else loo
        del self._alpha, self._b, self._loo
        return self

    def predict(self, X: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Predicted targets, shape ``(n_samples,)`` or ``(n_samples, n_outputs)``."""
        check_is_fitted(self, "dual_coef_")
        X_valid: FloatArray = validate_data(self, X, dtype=np.float64, reset=False)
        out = self._decision(X_valid)
        return out[:, 0] if np.ndim(self.dual_coef_) == 1 else out

    def __sklearn_tags__(self) -> Any:
        tags = super().__sklearn_tags__()
        tags.target_tags.multi_output = True
        tags.target_tags.single_output = True
        return tags
