"""LS-SVM classification (Suykens): +-1 targets, one-vs-rest for more classes."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_is_fitted, validate_data

from gprwarn.lssvm._base import FloatArray, LSSVMBase


def code_targets(y: npt.NDArray, classes: npt.NDArray) -> npt.NDArray[np.float64]:
    """+-1 coding: one column for two classes (``classes[1]`` is +1), else one per class."""
    if len(classes) == 2:
        return np.where(y == classes[1], 1.0, -1.0)[:, None]
    return np.where(y[:, None] == classes[None, :], 1.0, -1.0)


class LSSVMClassifier(ClassifierMixin, LSSVMBase, BaseEstimator):
    """Least-squares support vector machine classification with a bias term.

    Binary: the LS-SVM regression of targets +-1 (``classes_[1]`` is +1), the
    class is the sign of the decision function. More classes: one-vs-rest, one
    +-1 column per class, all columns solved with the same Cholesky factor
    (the kernel matrix does not depend on the target), the class is the
    column with the largest decision value. Inputs are standardised inside
    the estimator; see :class:`~gprwarn.lssvm.LSSVMRegressor` for the
    parameters, which are the same.

    Parameters
    ----------
    gamma, kernel, sigma, degree, coef0, kernel_params, standardize, n_components, random_state,
    compute_loo
        As for :class:`~gprwarn.lssvm.LSSVMRegressor`.

    Attributes
    ----------
    classes_ : ndarray of shape (n_classes,)
    dual_coef_ : ndarray of shape (n_basis,) (binary) or (n_basis, n_classes)
    intercept_ : float (binary) or ndarray of shape (n_classes,)
    X_fit_, x_mean_, x_scale_, sigma_, jitter_, n_features_in_
        As for the regressor.
    loo_residuals_ : ndarray of shape (n_samples,) or (n_samples, n_classes)
        Closed-form leave-one-out residuals of the +-1 coded targets; the
        leave-one-out decision value is ``coded target - residual``. Only
        with ``compute_loo``.
    """

    def fit(self, X: npt.ArrayLike, y: npt.ArrayLike) -> LSSVMClassifier:
        """Fit the model.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
        y : array-like of shape (n_samples,)
            Class labels; at least two distinct ones.

        Returns
        -------
        self
        """
        X_valid: FloatArray
        X_valid, y_valid = validate_data(self, X, y, dtype=np.float64)
        check_classification_targets(y_valid)
        self.classes_ = np.unique(y_valid)
        if len(self.classes_) < 2:
            raise ValueError(
                "LSSVMClassifier needs samples of at least 2 classes; "
                f"got 1 class: {self.classes_[0]!r}"
            )
        self._fit_coded(X_valid, code_targets(y_valid, self.classes_))
        binary = len(self.classes_) == 2
        self.dual_coef_ = self._alpha[:, 0] if binary else self._alpha
        self.intercept_ = float(self._b[0]) if binary else self._b
        self.__dict__.pop("loo_residuals_", None)  # a refit without LOO must not keep stale ones
        if self._loo is not None:
            self.loo_residuals_ = self._loo[:, 0] if binary else self._loo
        del self._alpha, self._b, self._loo
        return self

    def decision_function(self, X: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Decision values: ``(n_samples,)`` for two classes, else ``(n_samples, n_classes)``."""
        check_is_fitted(self, "dual_coef_")
        X_valid: FloatArray = validate_data(self, X, dtype=np.float64, reset=False)
        out = self._decision(X_valid)
        return out[:, 0] if len(self.classes_) == 2 else out

    def predict(self, X: npt.ArrayLike) -> npt.NDArray:
        """Predicted class labels, shape ``(n_samples,)``."""
        scores = self.decision_function(X)
        if scores.ndim == 1:
            return self.classes_[(scores > 0).astype(int)]
        return self.classes_[np.argmax(scores, axis=1)]
