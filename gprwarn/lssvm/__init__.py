"""Least-squares support vector machines (Suykens) as scikit-learn estimators.

``LSSVMRegressor`` and ``LSSVMClassifier`` solve the bordered LS-SVM system
through one Cholesky factor; ``LSSVMRegressorCV`` and ``LSSVMClassifierCV``
choose ``(gamma, sigma)`` from closed-form leave-one-out residuals;
``save_model``/``load_model`` store a fitted model as plain JSON.
"""

from gprwarn.lssvm._base import JitterWarning
from gprwarn.lssvm.classifier import LSSVMClassifier
from gprwarn.lssvm.cv import LSSVMClassifierCV, LSSVMRegressorCV
from gprwarn.lssvm.io import ModelFileError, load_model, save_model
from gprwarn.lssvm.regressor import LSSVMRegressor

__all__ = [
    "JitterWarning",
    "LSSVMClassifier",
    "LSSVMClassifierCV",
    "LSSVMRegressor",
    "LSSVMRegressorCV",
    "ModelFileError",
    "load_model",
    "save_model",
]
