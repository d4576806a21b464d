"""Applying a learned model: its file format, the numpy predictor, the operating point.

This is the part of :mod:`gprwarn.learn` an ``ingest`` imports, so it stays
light: the standard library's ``json``, ``hashlib`` and ``base64``, numpy, and the
survey module's constants (which an ingest has loaded already), nothing else (no
scikit-learn, no training code). Training,
saving and the full scikit-learn estimator live in :mod:`gprwarn.learn.model`.

The model file (``learn`` format version 2) is one JSON object, plain data
(nothing is unpickled, no code runs when it is read)::

    {"format": "gprwarn.learn", "format_version": 2,
     "name": "model", "input_names": [...], "input_version": 1, "trend_epochs": 2,
     "states": [...], "labels": {...}, "info": {...},
     "operating_point": {"warning": w, "critical": c, ...},
     "gate": "h1_drop_band", "block_tracking": "tracked",
     "lssvm": {"estimator": "...", "params": {...}, "fitted": {...}},
     "checksum": "sha256:<hex of the canonical JSON of everything else>"}

``lssvm`` is the LS-SVM's own model file (:func:`gprwarn.lssvm.save_model`)
less its format header and checksum, with every numeric array of eight or
more values stored as ``{"dtype": "<f8", "shape": [...], "base64": "..."}``
(the little-endian bytes, so the values are bit for bit the fitted ones).
Parsing and hashing such a file costs about a millisecond, where the same
arrays as JSON number lists cost tens (the decimal conversions and the
canonical re-serialisation the checksum needs); that is what keeps loading a
model under the 50 ms the issue allows an ingest.

Reading checks the format and its version, the checksum (any edit or
truncation is refused), the input definition, the gate, the operating point,
and the type, finiteness and shape of every array the predictor uses; each
refusal is a :class:`LearnedModelError` naming the file, the field and the rule.
"""

from __future__ import annotations

import base64
import math
import os
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np
import numpy.typing as npt

from gprwarn.exceptions import LearnedModelError
from gprwarn.learn.inputs import INPUT_NAMES, INPUT_SETS, INPUT_VERSION, TREND_EPOCHS
from gprwarn.plainfile import checksum, read_json_object
from gprwarn.survey import BLOCK_TRACKING

LEARN_FORMAT = "gprwarn.learn"
LEARN_FORMAT_VERSION = 2

#: The gate of a model trained by this gprwarn: it may raise a level only on an epoch
#: whose longest H1 bar has left its noise band (:func:`gprwarn.learn.inputs.gate_open`).
GATE = "h1_drop_band"
#: Gates a model file may name ("none": the classifier alone decides, every epoch).
GATES = (GATE, "none")

#: Arrays with at least this many values are stored as base64 bytes, smaller ones as JSON.
_PACK_MIN = 8
_DTYPES = {"<f8": np.dtype("<f8"), "<i8": np.dtype("<i8")}


class State(IntEnum):
    """The per-epoch damage state; the values are the class labels the model learns."""

    STABLE = 0
    DAMAGED = 1
    COLLAPSE_IMMINENT = 2

    @property
    def label(self) -> str:
        return self.name.lower().replace("_", " ")


def decision_matrix(decision: npt.ArrayLike, classes: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Decision values as one column per state (stable, damaged, imminent); -inf if unseen."""
    d = np.asarray(decision, dtype=np.float64)
    columns: list[int] = np.asarray(classes).tolist()
    out = np.full((len(d), len(State)), -np.inf)
    if len(columns) == 2:  # one column: positive means columns[1]
        d = d.reshape(len(d), -1)[:, 0]
        out[:, columns[0]], out[:, columns[1]] = -d, d
    else:
        for j, c in enumerate(columns):
            out[:, c] = d[:, j]
    return out


def alarm_scores(
    decision: npt.ArrayLike, classes: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """How far an epoch is from stable, and from collapse imminent, in decision units.

    ``warning = max(d_damaged, d_imminent) - d_stable`` and
    ``critical = d_imminent - max(d_stable, d_damaged)``; the plain argmax
    classifier alarms where they are above 0.
    """
    m = decision_matrix(decision, classes)
    with np.errstate(invalid="ignore"):
        warn = np.maximum(m[:, 1], m[:, 2]) - m[:, 0]
        crit = m[:, 2] - np.maximum(m[:, 0], m[:, 1])
    return warn, crit


@dataclass(eq=False)
class LearnedModel:
    """A fitted classifier of damage states and the definition of its inputs.

    Attributes
    ----------
    estimator
        The fitted :class:`~gprwarn.lssvm.LSSVMClassifierCV` (training, or
        ``load_learned_model(full=True)``) or an :class:`RBFPredictor` (a
        model file read for monitoring).
    name
        What findings call the model (the rule name), e.g. ``"model"``.
    input_names, input_version
        The inputs it reads, in order, and their definition's version.
    trend_epochs
        Epochs before the evaluated one the inputs read.
    info
        What it was trained on (files, epochs per state, chosen hyperparameters).
    operating_point
        Thresholds of the warning and critical scores (:func:`alarm_scores`).
    gate
        :data:`GATE`: no level on an epoch whose longest H1 bar is inside its
        noise band; ``"none"``: the classifier decides every epoch.
    block_tracking
        The ``block_tracking`` of the sites it was trained on: ``"tracked"``,
        or ``"none"`` for surveys without block identities, whose region is
        chosen in every epoch and whose hole is read by its death
        (docs/TOPOLOGY.md, "Untracked sites"). A site is warned only by a
        model trained on its own kind (:func:`gprwarn.learn.rule.model_for`).
        Files written before the field existed are ``"tracked"``.
    """

    estimator: Any
    name: str = "model"
    input_names: tuple[str, ...] = INPUT_NAMES
    input_version: int = INPUT_VERSION
    trend_epochs: int = TREND_EPOCHS
    info: dict[str, Any] = field(default_factory=dict)
    operating_point: dict[str, float] = field(
        default_factory=lambda: {"warning": 0.0, "critical": 0.0}
    )
    gate: str = GATE
    block_tracking: str = "tracked"

    def state_scores(self, X: npt.ArrayLike) -> tuple[npt.NDArray, npt.NDArray]:
        """``(warning score, critical score)`` of input rows (see :func:`alarm_scores`)."""
        return alarm_scores(self.decision_function(X), self.estimator.classes_)

    def assess(
        self, X: npt.ArrayLike, gate_open: npt.ArrayLike | None = None
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray, npt.NDArray]:
        """States at the model's operating point, and the two scores.

        Collapse imminent where the critical score passes its threshold, else
        damaged where the warning score passes its own, else stable. Rows
        whose ``gate_open`` is False are stable whatever the scores (the
        scores are returned unchanged); None means every gate is open.
        """
        warn, crit = self.state_scores(X)
        states = np.where(
            crit > self.operating_point["critical"],
            State.COLLAPSE_IMMINENT,
            np.where(warn > self.operating_point["warning"], State.DAMAGED, 0),
        ).astype(np.int64)
        if gate_open is not None and self.gate != "none":
            states = np.where(np.asarray(gate_open, dtype=bool), states, 0).astype(np.int64)
        return states, warn, crit

    def predict(self, X: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """Damage states (:class:`~gprwarn.learn.State` values) of input rows (argmax)."""
        return np.asarray(self.estimator.predict(np.atleast_2d(X)), dtype=np.int64)

    def decision_function(self, X: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """The LS-SVM's decision values (one column per state for three states)."""
        return np.asarray(self.estimator.decision_function(np.atleast_2d(X)), dtype=np.float64)


class RBFPredictor:
    """Decision values of a fitted RBF LS-SVM classifier from its stored arrays, in numpy only.

    ``ingest`` must not pay for importing scikit-learn (seconds on a busy
    machine) to apply a model: this computes ``K(x, X_fit_) dual_coef_ +
    intercept_`` on the standardised input, with ``K = exp(-|x - y|^2 / (2
    sigma^2))`` as :func:`gprwarn.lssvm._base.kernel_matrix` defines it. The
    distances are taken from differences rather than sklearn's ``|x|^2 -
    2x'y + |y|^2``, so the two agree to rounding (about 1e-12 relative; tests
    compare them). Prediction only: fitting stays with :mod:`gprwarn.lssvm`.
    """

    def __init__(self, params: dict[str, Any], fitted: dict[str, Any]):
        self.X_fit_ = np.asarray(fitted["X_fit_"], dtype=np.float64)
        self.x_mean_ = np.asarray(fitted["x_mean_"], dtype=np.float64)
        self.x_scale_ = np.asarray(fitted["x_scale_"], dtype=np.float64)
        self.classes_ = np.asarray(fitted["classes_"])
        n = self.X_fit_.shape[0]
        self.dual_coef_ = np.asarray(fitted["dual_coef_"], dtype=np.float64).reshape(n, -1)
        self.intercept_ = np.atleast_1d(np.asarray(fitted["intercept_"], dtype=np.float64))
        self.sigma_ = float(fitted["sigma_"] if "sigma_" in fitted else params["sigma"])
        self.n_features_in_ = int(fitted["n_features_in_"])
        d = self.n_features_in_
        if self.X_fit_.ndim != 2 or self.X_fit_.shape[1] != d:
            raise ValueError(f"X_fit_ must have shape (samples, {d})")
        if self.x_mean_.shape != (d,) or self.x_scale_.shape != (d,):
            raise ValueError(f"x_mean_ and x_scale_ must have shape ({d},)")
        k = 1 if len(self.classes_) == 2 else len(self.classes_)
        if self.dual_coef_.shape[1] != k or self.intercept_.shape != (k,):
            raise ValueError(f"dual_coef_ and intercept_ must have {k} column(s)")
        arrays = (self.X_fit_, self.x_mean_, self.x_scale_, self.dual_coef_, self.intercept_)
        if not all(np.all(np.isfinite(a)) for a in arrays):
            raise ValueError("the fitted arrays must be finite")
        if not (math.isfinite(self.sigma_) and self.sigma_ > 0 and np.all(self.x_scale_)):
            raise ValueError("sigma_ must be finite and > 0, x_scale_ non-zero")

    def decision_function(self, X: npt.ArrayLike) -> npt.NDArray[np.float64]:
        Xs = (np.atleast_2d(np.asarray(X, dtype=np.float64)) - self.x_mean_) / self.x_scale_
        d2 = np.sum((Xs[:, None, :] - self.X_fit_[None, :, :]) ** 2, axis=2)
        out = np.exp(-0.5 / self.sigma_**2 * d2) @ self.dual_coef_ + self.intercept_
        return out[:, 0] if len(self.classes_) == 2 else out

    def predict(self, X: npt.ArrayLike) -> npt.NDArray:
        scores = self.decision_function(X)
        if scores.ndim == 1:
            return self.classes_[(scores > 0).astype(int)]
        return self.classes_[np.argmax(scores, axis=1)]


# ---------------------------------------------------------------- the file


def pack(value: Any) -> Any:
    """A fitted attribute as stored: numeric arrays of :data:`_PACK_MIN`+ values as base64."""
    if isinstance(value, list) and value:
        a = np.asarray(value)
        if a.size >= _PACK_MIN and a.dtype.kind in "fi":
            dtype = "<f8" if a.dtype.kind == "f" else "<i8"
            raw = np.ascontiguousarray(a, dtype=_DTYPES[dtype]).tobytes()
            return {
                "dtype": dtype,
                "shape": list(a.shape),
                "base64": base64.b64encode(raw).decode("ascii"),
            }
    return value


def unpack(file: str, key: str, value: Any) -> Any:
    """The array a packed attribute holds (a plain JSON value is returned as it is)."""
    if not (isinstance(value, dict) and "base64" in value):
        return value
    try:
        dtype = _DTYPES[value["dtype"]]
        shape = tuple(int(n) for n in value["shape"])
        raw = base64.b64decode(value["base64"], validate=True)
        a = np.frombuffer(raw, dtype=dtype)
        if a.size != math.prod(shape):
            raise ValueError(f"{a.size} values for shape {list(shape)}")
    except (KeyError, TypeError, ValueError) as exc:
        raise LearnedModelError(file, f"lssvm.fitted.{key}", f"is malformed: {exc}") from None
    return a.reshape(shape)


def read_document(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The verified JSON document of a model file (format, version, checksum, fields).

    Raises
    ------
    LearnedModelError
        When the file is missing, not JSON, of another format or version,
        edited, or lacks a field.
    """
    file = str(path)
    document = read_json_object(path, LearnedModelError)
    if document.get("format") != LEARN_FORMAT:
        if "learn" in document or document.get("format") == "gprwarn.lssvm":
            raise LearnedModelError(
                file,
                "format",
                "is a learned-model file of gprwarn's first format (LS-SVM JSON with a "
                "'learn' object); this gprwarn reads format version "
                f"{LEARN_FORMAT_VERSION}: retrain it with `gprwarn train`",
            )
        raise LearnedModelError(file, "format", f"must be {LEARN_FORMAT!r}")
    if document.get("format_version") != LEARN_FORMAT_VERSION:
        raise LearnedModelError(
            file,
            "format_version",
            f"is {document.get('format_version')!r}; this gprwarn reads {LEARN_FORMAT_VERSION}: "
            "retrain it with `gprwarn train`",
        )
    if document.get("checksum") != checksum(document):
        raise LearnedModelError(
            file, "checksum", "does not match the content (the file was edited or corrupted)"
        )
    for key in ("name", "input_names", "input_version", "operating_point", "gate", "lssvm"):
        if key not in document:
            raise LearnedModelError(file, key, "is missing")
    part = document["lssvm"]
    if not isinstance(part, dict) or not all(k in part for k in ("estimator", "params", "fitted")):
        raise LearnedModelError(file, "lssvm", "must hold 'estimator', 'params' and 'fitted'")
    return document


def read_model(path: str | os.PathLike[str]) -> LearnedModel:
    """A model file as a :class:`LearnedModel` with an :class:`RBFPredictor` (numpy only).

    Raises
    ------
    LearnedModelError
        See :func:`read_document`; also when the inputs are not the ones this
        gprwarn computes, or a field the predictor or the rule reads is malformed.
    """
    file = str(path)
    document = read_document(path)
    version = document["input_version"]
    names = INPUT_SETS.get(version) if isinstance(version, int) else None
    if names is None or document["input_names"] != list(names):
        versions = ", ".join(f"{v} {list(n)!r}" for v, n in INPUT_SETS.items())
        raise LearnedModelError(
            file,
            "input_version",
            f"the model reads inputs version {version!r} {document['input_names']!r}; this "
            f"gprwarn computes versions {versions}: retrain it with `gprwarn train`",
        )
    part = document["lssvm"]
    if part["estimator"] not in ("LSSVMClassifier", "LSSVMClassifierCV"):
        raise LearnedModelError(file, "lssvm.estimator", "must be an LS-SVM classifier")
    params, fitted = part["params"], part["fitted"]
    if not isinstance(params, dict) or not isinstance(fitted, dict):
        raise LearnedModelError(file, "lssvm", "params and fitted must be objects")
    if params.get("kernel") != "rbf" or params.get("n_components") is not None:
        raise LearnedModelError(file, "lssvm.params", "the predictor reads exact RBF models only")
    needed = ("X_fit_", "x_mean_", "x_scale_", "classes_", "dual_coef_", "intercept_")
    for key in (*needed, "n_features_in_"):
        if key not in fitted:
            raise LearnedModelError(file, f"lssvm.fitted.{key}", "is missing")
    arrays = {k: unpack(file, k, fitted[k]) for k in needed}
    arrays["n_features_in_"] = fitted["n_features_in_"]
    if "sigma_" in fitted:
        arrays["sigma_"] = fitted["sigma_"]
    try:
        estimator = RBFPredictor(params, arrays)
    except (KeyError, TypeError, ValueError) as exc:
        raise LearnedModelError(file, "lssvm.fitted", f"is malformed: {exc}") from None
    if estimator.n_features_in_ != len(names):
        raise LearnedModelError(
            file, "lssvm.fitted.n_features_in_", f"must be {len(names)} (one per input)"
        )
    known = {s.value for s in State}
    if not set(estimator.classes_.tolist()) <= known:
        raise LearnedModelError(
            file, "lssvm.fitted.classes_", f"must be states among {sorted(known)}"
        )
    point = document["operating_point"]
    if not isinstance(point, dict) or not all(
        isinstance(point.get(k), int | float) and math.isfinite(point[k])
        for k in ("warning", "critical")
    ):
        raise LearnedModelError(
            file, "operating_point", "must give finite 'warning' and 'critical' thresholds"
        )
    if document["gate"] not in GATES:
        raise LearnedModelError(file, "gate", f"must be one of {list(GATES)}")
    name = document["name"]
    if not isinstance(name, str) or not name:
        raise LearnedModelError(file, "name", "must be a non-empty string")
    tracking = document.get("block_tracking", "tracked")
    if tracking not in BLOCK_TRACKING:
        raise LearnedModelError(file, "block_tracking", f"must be one of {list(BLOCK_TRACKING)}")
    trend = document.get("trend_epochs", TREND_EPOCHS)
    if not isinstance(trend, int) or not 0 <= trend <= 100:
        raise LearnedModelError(file, "trend_epochs", "must be an integer in [0, 100]")
    return LearnedModel(
        estimator,
        name=name,
        input_names=tuple(document["input_names"]),
        input_version=int(document["input_version"]),
        trend_epochs=trend,
        info=dict(document.get("info") or {}),
        operating_point=dict(point),
        gate=str(document["gate"]),
        block_tracking=str(tracking),
    )
