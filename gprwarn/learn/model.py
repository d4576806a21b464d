"""Training the learned warning model, and its plain-data model file.

The model is a three-class :class:`~gprwarn.lssvm.LSSVMClassifierCV` (RBF
kernel, inputs standardised) on the per-epoch inputs of
:mod:`gprwarn.learn.inputs`, labelled with the states of
:mod:`gprwarn.learn.labels`; ``(gamma, sigma)`` are chosen by the closed-form
leave-one-out selector.

The model file is the LS-SVM's own JSON file (:func:`gprwarn.lssvm.save_model`:
plain data, checksummed) with one more top-level object, ``"learn"``, holding
what the estimator cannot know: the input definition (names and version),
the states, the label thresholds it was trained with, what it was trained on,
and a checksum of that object. ``load_model`` of the LS-SVM verifies its own
fields and ignores ``"learn"``; :func:`load_learned_model` verifies both.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from gprwarn.learn import labels
from gprwarn.learn.inputs import INPUT_NAMES, INPUT_VERSION, TREND_EPOCHS, SiteSequence

LEARN_FORMAT = "gprwarn.learn"
LEARN_FORMAT_VERSION = 1

#: Hyperparameter grid of the leave-one-out selector (the LS-SVM's defaults, thinned:
#: a campaign has hundreds of epochs, and the selector costs one eigendecomposition per width).
GAMMAS: tuple[float, ...] = tuple(float(g) for g in np.logspace(-1, 5, 13))
SIGMA_FACTORS: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0)


class LearnedModelError(ValueError):
    """A learned model file is malformed, edited, or made for other inputs."""

    def __init__(self, file: str, field: str, rule: str):
        self.file, self.field, self.rule = file, field, rule
        super().__init__(f"{file}: {field}: {rule}")


@dataclass(eq=False)
class LearnedModel:
    """A fitted classifier of damage states and the definition of its inputs.

    Attributes
    ----------
    estimator
        The fitted :class:`~gprwarn.lssvm.LSSVMClassifierCV` (or
        ``LSSVMClassifier`` once loaded from a file).
    name
        What findings call the model (the rule name), e.g. ``"model"``.
    input_names, input_version
        The inputs it reads, in order, and their definition's version.
    trend_epochs
        Epochs before the evaluated one the inputs read.
    info
        What it was trained on (files, epochs per state, chosen hyperparameters).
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

    def state_scores(self, X: npt.ArrayLike) -> tuple[npt.NDArray, npt.NDArray]:
        """``(warning score, critical score)`` of input rows (see :func:`alarm_scores`)."""
        return alarm_scores(self.decision_function(X), self.estimator.classes_)

    def assess(self, X: npt.ArrayLike) -> tuple[npt.NDArray[np.int64], npt.NDArray, npt.NDArray]:
        """States at the model's operating point, and the two scores.

        Collapse imminent where the critical score passes its threshold, else
        damaged where the warning score passes its own, else stable.
        """
        warn, crit = self.state_scores(X)
        states = np.where(
            crit > self.operating_point["critical"],
            labels.State.COLLAPSE_IMMINENT,
            np.where(warn > self.operating_point["warning"], labels.State.DAMAGED, 0),
        ).astype(np.int64)
        return states, warn, crit

    def predict(self, X: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """Damage states (:class:`~gprwarn.learn.labels.State` values) of input rows."""
        return np.asarray(self.estimator.predict(np.atleast_2d(X)), dtype=np.int64)

    def decision_function(self, X: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """The LS-SVM's decision values (one column per state for three states)."""
        return np.asarray(self.estimator.decision_function(np.atleast_2d(X)), dtype=np.float64)


#: False-alarm rate the operating point allows on the training epochs labelled stable.
FALSE_ALARM_TARGET = 0.01
#: Folds of sites for the out-of-site decisions the operating point is set on.
OPERATING_FOLDS = 8


def decision_matrix(decision: npt.ArrayLike, classes: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Decision values as one column per state (stable, damaged, imminent); -inf if unseen."""
    d = np.asarray(decision, dtype=np.float64)
    classes = np.asarray(classes).tolist()
    out = np.full((len(d), len(labels.State)), -np.inf)
    if len(classes) == 2:  # one column: positive means classes[1]
        d = d.reshape(len(d), -1)[:, 0]
        out[:, classes[0]], out[:, classes[1]] = -d, d
    else:
        for j, c in enumerate(classes):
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


def out_of_site_decisions(
    estimator: Any,
    X: npt.NDArray[np.float64],
    y: npt.NDArray[np.int64],
    groups: npt.NDArray[np.int64],
    folds: int = OPERATING_FOLDS,
) -> npt.NDArray[np.float64]:
    """Decision values of every training epoch from a model that saw none of its site's epochs.

    The epochs of one site are alike (same rock, same survey), so the
    leave-one-epoch-out decisions are optimistic for a new site: the
    operating point is set on these instead. Sites are dealt to ``folds``
    folds (``GroupKFold``); each fold is refitted with the selected
    ``(gamma, sigma)``; a fold whose training part lacks a state keeps the
    full model's decisions for it (a state never seen cannot be predicted).
    """
    from sklearn.model_selection import GroupKFold

    from gprwarn.lssvm import LSSVMClassifier

    classes = np.asarray(estimator.classes_)
    width = 1 if len(classes) == 2 else len(classes)
    out = np.asarray(estimator.decision_function(X), dtype=np.float64).reshape(len(X), width)
    k = min(folds, len(np.unique(groups)))
    if k < 2:
        return out
    for fit_idx, held_idx in GroupKFold(n_splits=k).split(X, y, groups):
        if not np.array_equal(np.unique(y[fit_idx]), classes):
            continue
        part = LSSVMClassifier(
            gamma=estimator.gamma_, sigma=estimator.sigma_, compute_loo=False
        ).fit(X[fit_idx], y[fit_idx])
        out[held_idx] = np.asarray(part.decision_function(X[held_idx])).reshape(-1, width)
    return out


def operating_point(
    decisions: npt.NDArray[np.float64],
    classes: npt.ArrayLike,
    y: npt.NDArray[np.int64],
    target: float = FALSE_ALARM_TARGET,
) -> dict[str, float]:
    """Thresholds of the two scores that keep the stable epochs' false alarms at ``target``.

    ``decisions`` are out-of-site decision values (:func:`out_of_site_decisions`).
    """
    from gprwarn.learn.evaluate import calibrate_threshold

    warn, crit = alarm_scores(decisions, classes)
    stable = y == labels.State.STABLE
    point = {"false_alarm_target": target}
    for key, score in (("warning", warn), ("critical", crit)):
        t = calibrate_threshold(score[stable], target) if stable.any() else math.nan
        point[key] = float(t) if math.isfinite(t) else 0.0  # nothing to calibrate: argmax
    return point


def _training_rows(
    sequences: Sequence[SiteSequence],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray]:
    xs, ys, gs, refs = [], [], [], []
    for g, seq in enumerate(sequences):
        X = seq.inputs()
        y = labels.states_from_truth(
            seq.truth,
            opening_height=seq.opening_height,
            reference=seq.reference_index,
            source=seq.source,
        )
        keep = np.all(np.isfinite(X), axis=1)
        xs.append(X[keep])
        ys.append(y[keep])
        gs.append(np.full(int(keep.sum()), g))
        refs.append((np.arange(len(X)) == seq.reference_index)[keep])
    if not xs:
        raise ValueError("no sequence to train on")
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(gs), np.concatenate(refs)


def training_set(
    sequences: Sequence[SiteSequence],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Inputs, states and sequence index of every usable epoch of ``sequences``.

    Epochs whose inputs are not finite (no barcode) are left out, as the
    rule leaves them out at monitoring time.
    """
    X, y, groups, _ = _training_rows(sequences)
    return X, y, groups


def train(
    sequences: Sequence[SiteSequence],
    *,
    name: str = "model",
    gammas: Sequence[float] = GAMMAS,
    sigma_factors: Sequence[float] = SIGMA_FACTORS,
) -> LearnedModel:
    """Fit the damage-state classifier on the epochs of labelled sequences.

    Raises
    ------
    ValueError
        When the sequences hold fewer than two states.
    """
    from gprwarn.lssvm import LSSVMClassifierCV

    X, y, groups, is_reference = _training_rows(sequences)
    sigmas = [f * np.sqrt(X.shape[1]) for f in sigma_factors]
    estimator = LSSVMClassifierCV(gammas=tuple(gammas), sigmas=sigmas)
    estimator.fit(X, y)
    decisions = out_of_site_decisions(estimator, X, y, groups)
    # The reference epoch is the site's zero (every input 0) and never alarmed: leave it out
    # of the calibration, as the evaluation leaves it out of the false-alarm rate.
    keep = ~is_reference
    point = operating_point(decisions[keep], estimator.classes_, y[keep])
    counts = {labels.State(s).label: int((y == s).sum()) for s in np.unique(y)}
    info = {
        "sequences": len(sequences),
        "epochs": len(y),
        "epochs_per_state": counts,
        "gamma": float(estimator.gamma_),
        "sigma": float(estimator.sigma_),
        "loo_error": float(estimator.best_score_),
    }
    return LearnedModel(estimator, name=name, info=info, operating_point=point)


def _label_definition() -> dict[str, float]:
    return {
        "collapse_crown": labels.COLLAPSE_CROWN,
        "damage_crown": labels.DAMAGE_CROWN,
        "damage_broken": labels.DAMAGE_BROKEN,
        "imminent_growth": labels.IMMINENT_GROWTH,
    }


def _learn_checksum(learn: dict[str, Any]) -> str:
    body = {k: v for k, v in learn.items() if k != "checksum"}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return "sha256:" + hashlib.sha256(text.encode()).hexdigest()


def save_learned_model(model: LearnedModel, path: str | os.PathLike[str]) -> None:
    """Write the model file (plain JSON), atomically."""
    from gprwarn.lssvm import save_model

    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
    os.close(fd)
    try:
        save_model(model.estimator, tmp)
        document = json.loads(Path(tmp).read_text())
        learn: dict[str, Any] = {
            "format": LEARN_FORMAT,
            "format_version": LEARN_FORMAT_VERSION,
            "name": model.name,
            "input_names": list(model.input_names),
            "input_version": int(model.input_version),
            "trend_epochs": int(model.trend_epochs),
            "states": [s.label for s in labels.State],
            "labels": _label_definition(),
            "info": model.info,
            "operating_point": model.operating_point,
        }
        learn["checksum"] = _learn_checksum(learn)
        document["learn"] = learn
        Path(tmp).write_text(json.dumps(document, allow_nan=False, separators=(",", ":")))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class RBFPredictor:
    """Decision values of a fitted RBF LS-SVM classifier from its model file, in numpy only.

    ``ingest`` must not pay for importing scikit-learn (seconds on a busy
    machine) to apply a model: this reads the estimator's stored arrays and
    computes ``K(x, X_fit_) dual_coef_ + intercept_`` on the standardised
    input, with ``K = exp(-|x - y|^2 / (2 sigma^2))`` as
    :func:`gprwarn.lssvm._base.kernel_matrix` defines it. The distances are
    taken from differences rather than sklearn's ``|x|^2 - 2x'y + |y|^2``, so
    the two agree to rounding (about 1e-12 relative; tests compare them).
    Prediction only: fitting stays with :mod:`gprwarn.lssvm`.
    """

    def __init__(self, params: dict[str, Any], fitted: dict[str, Any]):
        self.X_fit_ = np.asarray(fitted["X_fit_"], dtype=np.float64)
        self.x_mean_ = np.asarray(fitted["x_mean_"], dtype=np.float64)
        self.x_scale_ = np.asarray(fitted["x_scale_"], dtype=np.float64)
        self.classes_ = np.asarray(fitted["classes_"])
        n = self.X_fit_.shape[0]
        self.dual_coef_ = np.asarray(fitted["dual_coef_"], dtype=np.float64).reshape(n, -1)
        self.intercept_ = np.atleast_1d(np.asarray(fitted["intercept_"], dtype=np.float64))
        self.sigma_ = float(fitted.get("sigma_", params.get("sigma")))
        self.n_features_in_ = int(fitted["n_features_in_"])
        d = self.n_features_in_
        if self.X_fit_.ndim != 2 or self.X_fit_.shape[1] != d:
            raise ValueError(f"X_fit_ must have shape (samples, {d})")
        if self.x_mean_.shape != (d,) or self.x_scale_.shape != (d,):
            raise ValueError(f"x_mean_ and x_scale_ must have shape ({d},)")
        k = 1 if len(self.classes_) == 2 else len(self.classes_)
        if self.dual_coef_.shape[1] != k or self.intercept_.shape != (k,):
            raise ValueError(f"dual_coef_ and intercept_ must have {k} column(s)")
        if not (np.all(np.isfinite(self.X_fit_)) and self.sigma_ > 0 and np.all(self.x_scale_)):
            raise ValueError("X_fit_ must be finite, sigma_ and x_scale_ non-zero")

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


def _check_lssvm_part(file: str, document: dict[str, Any]) -> None:
    """The LS-SVM file's own checks that prediction relies on, without importing it."""
    for key in ("format", "format_version", "estimator", "params", "fitted", "checksum"):
        if key not in document:
            raise LearnedModelError(file, key, "is missing")
    if document["format"] != "gprwarn.lssvm" or document["format_version"] != 1:
        raise LearnedModelError(file, "format", "must be gprwarn.lssvm version 1")
    # The same canonical form as gprwarn.lssvm.io, so an edit anywhere is caught.
    body = {k: document[k] for k in ("format", "format_version", "estimator", "params", "fitted")}
    try:
        text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except ValueError:
        raise LearnedModelError(file, "fitted", "holds a non-finite number") from None
    if document["checksum"] != "sha256:" + hashlib.sha256(text.encode()).hexdigest():
        raise LearnedModelError(
            file, "checksum", "does not match the content (the file was edited or corrupted)"
        )
    if document["estimator"] not in ("LSSVMClassifier", "LSSVMClassifierCV"):
        raise LearnedModelError(file, "estimator", "must be an LS-SVM classifier")
    params, fitted = document["params"], document["fitted"]
    if params.get("kernel") != "rbf" or params.get("n_components") is not None:
        raise LearnedModelError(file, "params", "the fast predictor reads exact RBF models only")
    for key in ("X_fit_", "x_mean_", "x_scale_", "classes_", "dual_coef_", "intercept_"):
        if key not in fitted:
            raise LearnedModelError(file, f"fitted.{key}", "is missing")


def load_learned_model(path: str | os.PathLike[str], *, full: bool = False) -> LearnedModel:
    """Read a model file written by :func:`save_learned_model`.

    Parameters
    ----------
    full
        Load the scikit-learn estimator through :func:`gprwarn.lssvm.load_model`
        (to refit or inspect it). By default the model is an
        :class:`RBFPredictor`, which needs numpy only: what ``ingest`` uses.

    Raises
    ------
    LearnedModelError
        When the file is missing, malformed or edited, or its inputs are not
        the ones this gprwarn computes (another input version).
    gprwarn.lssvm.ModelFileError
        With ``full``, when the LS-SVM part of the file is refused.
    """
    file = str(path)
    if full:
        from gprwarn.lssvm import load_model

        estimator = load_model(path)  # checks the estimator's fields and their checksum
    try:
        document = json.loads(Path(path).read_text())
    except OSError as exc:
        raise LearnedModelError(file, "(file)", f"cannot be read: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise LearnedModelError(
            file, "(file)", f"is not valid JSON (truncated or corrupted?): {exc}"
        ) from None
    if not isinstance(document, dict):
        raise LearnedModelError(file, "(file)", "must hold one JSON object")
    if not full:
        _check_lssvm_part(file, document)
        try:
            estimator = RBFPredictor(document["params"], document["fitted"])
        except (KeyError, TypeError, ValueError) as exc:
            raise LearnedModelError(file, "fitted", f"is malformed: {exc}") from None
    learn = document.get("learn")
    if not isinstance(learn, dict):
        raise LearnedModelError(file, "learn", "is missing: not a gprwarn learned-model file")
    if learn.get("format") != LEARN_FORMAT:
        raise LearnedModelError(file, "learn.format", f"must be {LEARN_FORMAT!r}")
    if learn.get("format_version") != LEARN_FORMAT_VERSION:
        raise LearnedModelError(
            file,
            "learn.format_version",
            f"is {learn.get('format_version')!r}; this gprwarn reads {LEARN_FORMAT_VERSION}",
        )
    if learn.get("checksum") != _learn_checksum(learn):
        raise LearnedModelError(
            file, "learn.checksum", "does not match the content (edited or corrupted)"
        )
    if learn.get("input_version") != INPUT_VERSION or learn.get("input_names") != list(
        INPUT_NAMES
    ):
        raise LearnedModelError(
            file,
            "learn.input_version",
            f"the model reads inputs version {learn.get('input_version')!r} "
            f"{learn.get('input_names')!r}; this gprwarn computes version {INPUT_VERSION} "
            f"{list(INPUT_NAMES)!r}: retrain it with `gprwarn train`",
        )
    if int(getattr(estimator, "n_features_in_", -1)) != len(INPUT_NAMES):
        raise LearnedModelError(
            file, "fitted.n_features_in_", f"must be {len(INPUT_NAMES)} (one per input)"
        )
    known = {s.value for s in labels.State}
    if not set(np.asarray(estimator.classes_).tolist()) <= known:
        raise LearnedModelError(file, "fitted.classes_", f"must be states among {sorted(known)}")
    point = learn.get("operating_point")
    if not isinstance(point, dict) or not all(
        isinstance(point.get(k), int | float) and math.isfinite(point[k])
        for k in ("warning", "critical")
    ):
        raise LearnedModelError(
            file, "learn.operating_point", "must give finite 'warning' and 'critical' thresholds"
        )
    name = learn.get("name")
    if not isinstance(name, str) or not name:
        raise LearnedModelError(file, "learn.name", "must be a non-empty string")
    return LearnedModel(
        estimator,
        name=name,
        input_names=tuple(learn["input_names"]),
        input_version=int(learn["input_version"]),
        trend_epochs=int(learn.get("trend_epochs", TREND_EPOCHS)),
        info=dict(learn.get("info", {})),
        operating_point=point,
    )
