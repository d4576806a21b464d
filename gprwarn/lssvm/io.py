"""Fitted LS-SVM models as plain JSON: no pickle, no code runs when a model is loaded.

A model file is one JSON object::

    {"format": "gprwarn.lssvm", "format_version": 1,
     "estimator": "LSSVMClassifier",
     "params": {...},            # get_params(); the kernel must be named, not a callable
     "fitted": {...},            # every fitted attribute, arrays as nested lists
     "checksum": "sha256:<hex>"} # of the canonical JSON of the four fields above

Floats are written with Python's shortest round-trip representation, so a
loaded model predicts bit for bit what the saved one did. Loading checks the
format and its version, the checksum (any edit or truncation is refused), the
parameters, and the presence, type, finiteness and shape of every fitted
attribute against ``n_features_in_`` and the number of outputs or classes;
each refusal is a :class:`ModelFileError` naming the file, the field and the rule.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from gprwarn.exceptions import ModelFileError
from gprwarn.lssvm._base import KERNELS
from gprwarn.lssvm.classifier import LSSVMClassifier
from gprwarn.lssvm.cv import LSSVMClassifierCV, LSSVMRegressorCV
from gprwarn.lssvm.regressor import LSSVMRegressor
from gprwarn.plainfile import checksum, read_json_object, write_json_object

FORMAT = "gprwarn.lssvm"
FORMAT_VERSION = 1

_ESTIMATORS: dict[str, type[LSSVMRegressor] | type[LSSVMClassifier]] = {
    cls.__name__: cls
    for cls in (LSSVMRegressor, LSSVMClassifier, LSSVMRegressorCV, LSSVMClassifierCV)
}


#: The fields the checksum covers (a file's other fields are ignored).
_CHECKED = ("format", "format_version", "estimator", "params", "fitted")


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def save_model(model: Any, path: str | os.PathLike[str]) -> None:
    """Write a fitted LS-SVM estimator to a JSON model file, atomically.

    Parameters
    ----------
    model
        A fitted :class:`~gprwarn.lssvm.LSSVMRegressor`, ``LSSVMClassifier``,
        ``LSSVMRegressorCV`` or ``LSSVMClassifierCV``.
    path
        Destination; replaced only once the new file is completely written.

    Raises
    ------
    TypeError, ValueError
        As :func:`model_document`.
    """
    write_json_object(path, model_document(model))


def model_document(model: Any) -> dict[str, Any]:
    """The model file's JSON document of a fitted LS-SVM estimator, checksummed.

    Raises
    ------
    TypeError
        When the model is not one of gprwarn's LS-SVM estimators, or its kernel
        is a callable (code cannot be stored as plain data).
    ValueError
        When the model is not fitted or holds a non-finite value.
    """
    name = type(model).__name__
    if _ESTIMATORS.get(name) is not type(model):
        raise TypeError(f"save_model stores gprwarn LS-SVM estimators only, got {name}")
    if not hasattr(model, "dual_coef_"):
        raise ValueError(f"{name} is not fitted: call fit before save_model")
    params = model.get_params(deep=False)
    if callable(params["kernel"]):
        raise TypeError("a model with a callable kernel cannot be saved as plain data")
    if params.get("random_state") is not None and not isinstance(
        params["random_state"], int | np.integer
    ):
        raise TypeError("random_state must be an int or None to be saved")
    fitted = {
        k: _plain(v) for k, v in vars(model).items() if k.endswith("_") and not k.startswith("_")
    }
    document: dict[str, Any] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "estimator": name,
        "params": {k: _plain(v) for k, v in params.items()},
        "fitted": fitted,
    }
    try:
        document["checksum"] = checksum(document, _CHECKED)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} holds a value that is not plain finite data: {exc}") from None
    return document


def load_model(path: str | os.PathLike[str]) -> Any:
    """Read a model file written by :func:`save_model`.

    Returns
    -------
    The fitted estimator.

    Raises
    ------
    ModelFileError
        When the file is missing, not JSON, of another format or version,
        does not match its checksum, or has a missing or malformed field.
    """
    return model_from_document(read_json_object(path, ModelFileError), str(path))


def model_from_document(document: dict[str, Any], file: str) -> Any:
    """The fitted estimator a model file's document holds, after every check of :func:`load_model`.

    ``file`` names the document's origin in errors.
    """
    for key in ("format", "format_version", "estimator", "params", "fitted", "checksum"):
        if key not in document:
            raise ModelFileError(file, key, "is missing")
    if document["format"] != FORMAT:
        raise ModelFileError(file, "format", f"must be {FORMAT!r}, got {document['format']!r}")
    version = document["format_version"]
    if not isinstance(version, int) or isinstance(version, bool):
        raise ModelFileError(file, "format_version", "must be an integer")
    if version != FORMAT_VERSION:
        raise ModelFileError(
            file, "format_version", f"is {version}; this gprwarn reads version {FORMAT_VERSION}"
        )
    try:
        expected = checksum(document, _CHECKED)
    except ValueError:
        raise ModelFileError(file, "fitted", "holds a non-finite number") from None
    if document["checksum"] != expected:
        raise ModelFileError(
            file, "checksum", "does not match the content (the file was edited or corrupted)"
        )
    cls = _ESTIMATORS.get(document["estimator"])
    if cls is None:
        raise ModelFileError(
            file,
            "estimator",
            f"must be one of {sorted(_ESTIMATORS)}, got {document['estimator']!r}",
        )
    model = _build(file, cls, document["params"])
    _restore(file, model, document["fitted"])
    return model


def _build(file: str, cls: type, params: Any) -> Any:
    if not isinstance(params, dict):
        raise ModelFileError(file, "params", "must be an object")
    expected = set(cls().get_params(deep=False))
    if set(params) != expected:
        raise ModelFileError(
            file, "params", f"must have exactly the keys {sorted(expected)}, got {sorted(params)}"
        )
    if params["kernel"] not in KERNELS:
        raise ModelFileError(file, "params.kernel", f"must be one of {KERNELS}")
    model = cls(**params)
    if hasattr(model, "gamma"):
        try:
            model._check_params()
        except ValueError as exc:
            raise ModelFileError(file, "params", str(exc)) from None
    return model


def _array(file: str, fitted: dict[str, Any], key: str, ndims: tuple[int, ...]) -> np.ndarray:
    if key not in fitted:
        raise ModelFileError(file, f"fitted.{key}", "is missing")
    try:
        value = np.asarray(fitted[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise ModelFileError(
            file, f"fitted.{key}", "must be a rectangular array of numbers"
        ) from None
    if value.ndim not in ndims:
        raise ModelFileError(
            file,
            f"fitted.{key}",
            f"must have {' or '.join(map(str, ndims))} dimensions, got shape {value.shape}",
        )
    if not np.all(np.isfinite(value)):
        raise ModelFileError(file, f"fitted.{key}", "must be finite")
    return value


def _restore(file: str, model: Any, fitted: Any) -> None:
    if not isinstance(fitted, dict):
        raise ModelFileError(file, "fitted", "must be an object")
    d = fitted.get("n_features_in_")
    if not isinstance(d, int) or isinstance(d, bool) or d < 1:
        raise ModelFileError(file, "fitted.n_features_in_", "must be a positive integer")
    X_fit = _array(file, fitted, "X_fit_", (2,))
    dual = _array(file, fitted, "dual_coef_", (1, 2))
    intercept = _array(file, fitted, "intercept_", (0, 1))
    x_mean = _array(file, fitted, "x_mean_", (1,))
    x_scale = _array(file, fitted, "x_scale_", (1,))
    sigma = _array(file, fitted, "sigma_", (0,))
    n_basis = X_fit.shape[0]
    outputs = 1 if dual.ndim == 1 else dual.shape[1]

    def rule(ok: bool, key: str, text: str) -> None:
        if not ok:
            raise ModelFileError(file, f"fitted.{key}", text)

    rule(X_fit.shape[1] == d and n_basis >= 1, "X_fit_", f"must have shape (n_basis >= 1, {d})")
    rule(dual.shape[0] == n_basis, "dual_coef_", f"must have {n_basis} rows (as X_fit_)")
    rule(
        (dual.ndim == 1 and intercept.ndim == 0) or intercept.shape == (outputs,),
        "intercept_",
        "must be a number for one output, else one value per dual_coef_ column",
    )
    rule(x_mean.shape == (d,), "x_mean_", f"must have shape ({d},)")
    rule(x_scale.shape == (d,) and bool(np.all(x_scale > 0)), "x_scale_", f"must be ({d},), > 0")
    rule(float(sigma) > 0, "sigma_", "must be > 0")
    if getattr(model, "compute_loo", True) or "loo_residuals_" in fitted:
        loo = _array(file, fitted, "loo_residuals_", (dual.ndim,))
        rule(loo.ndim == 1 or loo.shape[1] == outputs, "loo_residuals_", "must match dual_coef_")
    values: dict[str, Any] = {
        "n_features_in_": d,
        "X_fit_": X_fit,
        "dual_coef_": dual,
        "intercept_": float(intercept) if intercept.ndim == 0 else intercept,
        "x_mean_": x_mean,
        "x_scale_": x_scale,
        "sigma_": float(sigma),
        "jitter_": float(_array(file, fitted, "jitter_", (0,))),
    }
    if getattr(model, "compute_loo", True) or "loo_residuals_" in fitted:
        values["loo_residuals_"] = loo
    if "feature_names_in_" in fitted:
        names = fitted["feature_names_in_"]
        rule(
            isinstance(names, list) and len(names) == d and all(isinstance(n, str) for n in names),
            "feature_names_in_",
            f"must be a list of {d} strings",
        )
        values["feature_names_in_"] = np.asarray(names, dtype=object)
    if isinstance(model, LSSVMClassifier):
        classes = fitted.get("classes_")
        # rule()'s check, written out so that mypy narrows classes to a list
        if not (isinstance(classes, list) and len(classes) >= 2):
            raise ModelFileError(file, "fitted.classes_", "must list >= 2 classes")
        kinds = {type(c) for c in classes}
        rule(
            len(kinds) == 1
            and kinds <= {str, int, float, bool}
            and len(set(classes)) == len(classes),
            "classes_",
            "must be distinct labels of one JSON type",
        )
        binary = len(classes) == 2
        rule(
            dual.ndim == 1 if binary else (dual.ndim == 2 and outputs == len(classes)),
            "dual_coef_",
            "must be 1-D for two classes, else one column per class",
        )
        values["classes_"] = np.asarray(classes)
    else:
        y_mean = _array(file, fitted, "y_mean_", (1,))
        y_scale = _array(file, fitted, "y_scale_", (1,))
        rule(y_mean.shape == (outputs,), "y_mean_", f"must have shape ({outputs},)")
        rule(y_scale.shape == (outputs,) and bool(np.all(y_scale > 0)), "y_scale_", "must be > 0")
        values["y_mean_"], values["y_scale_"] = y_mean, y_scale
    if hasattr(model, "gammas"):
        values["gamma_"] = float(_array(file, fitted, "gamma_", (0,)))
        values["best_score_"] = float(_array(file, fitted, "best_score_", (0,)))
        values["loo_scores_"] = _array(file, fitted, "loo_scores_", (2,))
    for key in fitted:
        rule(key in values, key, f"is not a fitted attribute of {type(model).__name__}")
    for key, value in values.items():
        setattr(model, key, value)
