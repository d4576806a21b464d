"""Training the learned warning model, and writing its plain-data model file.

The model is a three-class :class:`~gprwarn.lssvm.LSSVMClassifier` (RBF
kernel, inputs standardised) on the per-epoch inputs of
:mod:`gprwarn.learn.inputs`, labelled with the states of
:mod:`gprwarn.learn.labels`; ``(gamma, sigma)`` are chosen on folds that hold
out whole sequences (the closed-form leave-one-out point is kept beside it
in the model's ``info``). Its operating point (thresholds on the two alarm
scores) is set on out-of-site decisions of the training epochs, through the
model's gate (:func:`gprwarn.learn.inputs.gate_open`): false alarms on those
labelled stable, and CRITICAL on those labelled collapse imminent.

The file format (plain JSON, checksummed, arrays as base64 bytes) and the
numpy predictor that monitoring uses live in :mod:`gprwarn.learn.predict`,
which imports neither scikit-learn nor this module; :func:`load_learned_model`
here adds the full scikit-learn estimator on request.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from gprwarn.learn import labels
from gprwarn.learn.dataset import SiteSequence
from gprwarn.learn.inputs import INPUT_SETS, INPUT_VERSION, sequence_gates
from gprwarn.learn.predict import (
    GATE,
    LEARN_FORMAT,
    LEARN_FORMAT_VERSION,
    LearnedModel,
    LearnedModelError,
    RBFPredictor,
    alarm_scores,
    decision_matrix,
    pack,
    read_document,
    read_model,
    unpack,
)
from gprwarn.plainfile import checksum, write_json_object

__all__ = [
    "FALSE_ALARM_TARGET",
    "GAMMAS",
    "GATE",
    "LEARN_FORMAT",
    "LEARN_FORMAT_VERSION",
    "OPERATING_FOLDS",
    "SIGMA_FACTORS",
    "LearnedModel",
    "LearnedModelError",
    "RBFPredictor",
    "alarm_scores",
    "decision_matrix",
    "load_learned_model",
    "operating_point",
    "out_of_site_decisions",
    "save_learned_model",
    "train",
    "training_set",
]

#: Hyperparameter grid of the leave-one-out selector (the LS-SVM's defaults, thinned:
#: a campaign has hundreds of epochs, and the selector costs one reduction of K per width).
GAMMAS: tuple[float, ...] = tuple(float(g) for g in np.logspace(-1, 5, 13))
SIGMA_FACTORS: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0)


#: False-alarm rate the operating point allows on the training epochs labelled stable.
FALSE_ALARM_TARGET = 0.01
#: Share of the training epochs labelled collapse imminent that the operating point
#: gives CRITICAL (out of site), lowering the critical threshold below 0 if needed.
DETECTION_TARGET = 0.95
#: Folds of sites for the out-of-site decisions the operating point is set on.
OPERATING_FOLDS = 8


def out_of_site_decisions(
    estimator: Any,
    X: npt.NDArray[np.float64],
    y: npt.NDArray[np.int64],
    groups: npt.NDArray[np.int64],
    folds: int = OPERATING_FOLDS,
    *,
    gamma: float | None = None,
    sigma: float | None = None,
) -> npt.NDArray[np.float64]:
    """Decision values of every training epoch from a model that saw none of its site's epochs.

    The epochs of one site are alike (same rock, same survey), so the
    leave-one-epoch-out decisions are optimistic for a new site: the
    operating point is set on these instead. Sites are dealt to ``folds``
    folds (``GroupKFold``); each fold is refitted with the selected
    ``(gamma, sigma)`` (the estimator's chosen point unless given); a fold
    whose training part lacks a state keeps the full model's decisions for
    it (a state never seen cannot be predicted).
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
            gamma=estimator.gamma_ if gamma is None else gamma,
            sigma=estimator.sigma_ if sigma is None else sigma,
            compute_loo=False,
        ).fit(X[fit_idx], y[fit_idx])
        out[held_idx] = np.asarray(part.decision_function(X[held_idx])).reshape(-1, width)
    return out


def operating_point(
    decisions: npt.NDArray[np.float64],
    classes: npt.ArrayLike,
    y: npt.NDArray[np.int64],
    target: float = FALSE_ALARM_TARGET,
    gates: npt.NDArray[np.bool_] | None = None,
    detection: float = DETECTION_TARGET,
) -> dict[str, float]:
    """Thresholds of the two scores: false alarms at ``target``, CRITICAL on ``detection``.

    ``decisions`` are out-of-site decision values (:func:`out_of_site_decisions`)
    of training epochs, ``gates`` whether the model's gate lets each of them
    through (None: all). A stable epoch behind a closed gate cannot alarm, so
    it counts as a quiet epoch that did not; of the ``n`` stable epochs at
    most ``floor(target * n)`` may score above a threshold. A threshold is
    never below 0, the plain argmax classifier's: when the gate alone keeps
    the stable epochs quiet enough, the classifier decides as it was fitted
    instead of alarming on every epoch the gate lets through.

    One exception, for the critical threshold: where 0 gives CRITICAL to fewer
    than ``detection`` of the collapse-imminent epochs (a closed gate counts as
    a miss), it goes down to the highest value that reaches that share, or to
    the lowest imminent score the gate lets through if none does, but never
    below what the false-alarm target allows. The price is paid on damaged
    epochs, which then reach CRITICAL more often; ``detection=0`` restores the
    plain rule.
    """
    warn, crit = alarm_scores(decisions, classes)
    stable = y == labels.State.STABLE
    passed = stable if gates is None else stable & np.asarray(gates, dtype=bool)
    n = int(stable.sum())
    allowed = math.floor(target * n + 1e-9)
    point: dict[str, float] = {"false_alarm_target": target, "stable_epochs": n}
    for key, score in (("warning", warn), ("critical", crit)):
        values = np.sort(score[passed & np.isfinite(score)])[::-1]
        t = float(values[allowed]) if allowed < values.size else -math.inf
        floor = 0.0
        if key == "critical":
            floor = min(floor, _detecting_threshold(crit, y, gates, detection))
        point[key] = max(t, floor)
    point["detection_target"] = detection
    return point


def _detecting_threshold(
    crit: npt.NDArray[np.float64],
    y: npt.NDArray[np.int64],
    gates: npt.NDArray[np.bool_] | None,
    detection: float,
) -> float:
    """The highest critical threshold giving CRITICAL to ``detection`` of the imminent epochs.

    The lowest imminent score the gate lets through when no threshold reaches
    that share; +inf when there is nothing to detect.
    """
    imminent = y == labels.State.COLLAPSE_IMMINENT
    n = int(imminent.sum())
    if n == 0 or detection <= 0:
        return math.inf
    passed = imminent if gates is None else imminent & np.asarray(gates, dtype=bool)
    values = np.sort(crit[passed & np.isfinite(crit)])[::-1]
    if values.size == 0:
        return math.inf
    needed = math.ceil(detection * n - 1e-9)  # epochs that must score above the threshold
    if needed > values.size:
        needed = values.size
    # strictly above: just below the needed-th highest score
    return float(np.nextafter(values[needed - 1], -math.inf))


def _training_rows(
    sequences: Sequence[SiteSequence], version: int = INPUT_VERSION
) -> tuple[
    npt.NDArray[np.float64], npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray, npt.NDArray
]:
    """Inputs, states, site index, reference flag and gate of every usable epoch."""
    xs, ys, gs, refs, gates = [], [], [], [], []
    for g, seq in enumerate(sequences):
        X = seq.inputs(version)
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
        gates.append(sequence_gates(seq.reference, seq.observations)[keep])
    if not xs:
        raise ValueError("no sequence to train on")
    return (
        np.concatenate(xs),
        np.concatenate(ys),
        np.concatenate(gs),
        np.concatenate(refs),
        np.concatenate(gates),
    )


def training_set(
    sequences: Sequence[SiteSequence],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Inputs, states and sequence index of every usable epoch of ``sequences``.

    Epochs whose inputs are not finite (no barcode) are left out, as the
    rule leaves them out at monitoring time.
    """
    X, y, groups, _, _ = _training_rows(sequences)
    return X, y, groups


def train(
    sequences: Sequence[SiteSequence],
    *,
    name: str = "model",
    gammas: Sequence[float] = GAMMAS,
    sigma_factors: Sequence[float] = SIGMA_FACTORS,
    selection: str = "grouped",
    input_version: int = INPUT_VERSION,
    false_alarm_target: float = FALSE_ALARM_TARGET,
) -> LearnedModel:
    """Fit the damage-state classifier on the epochs of labelled sequences.

    Parameters
    ----------
    sequences
        The labelled training sequences.
    name
        The model's name in findings.
    gammas, sigma_factors
        The hyperparameter grid (widths as multiples of ``sqrt(n_inputs)``).
    selection
        ``"grouped"`` (default): the grid point with the smallest error when
        whole sequences are held out (:data:`OPERATING_FOLDS` folds,
        :func:`gprwarn.lssvm.cv.grouped_cv_errors`); the epochs of one
        sequence are alike, and epoch-level leave-one-out lets them leak.
        ``"loo"``: the closed-form leave-one-out point. Both points and both
        errors go into the model's ``info`` whichever is chosen.
    input_version
        Which inputs of :data:`gprwarn.learn.inputs.INPUT_SETS` the model reads.
    false_alarm_target
        Share of the training epochs labelled stable the operating point lets
        alarm (:func:`operating_point`).

    The model's ``block_tracking`` is its sequences': all tracked, or all
    without block identities (``"none"``), whose inputs differ (the hole read by
    its death, the region chosen in every epoch).

    Raises
    ------
    ValueError
        When the sequences hold fewer than two states, mix tracked and untracked
        sites, or for an unknown ``selection``.
    """
    from gprwarn.lssvm import LSSVMClassifier, LSSVMClassifierCV
    from gprwarn.lssvm.cv import grouped_cv_errors

    if selection not in ("grouped", "loo"):
        raise ValueError(f"selection must be 'grouped' or 'loo', got {selection!r}")
    if input_version not in INPUT_SETS:
        raise ValueError(f"input_version must be one of {sorted(INPUT_SETS)}")
    kinds = sorted({s.reference.block_tracking for s in sequences})
    if len(kinds) > 1:
        untracked = [s.source for s in sequences if s.reference.block_tracking != "tracked"]
        raise ValueError(
            f"the sequences mix tracked and untracked sites ({len(untracked)} of "
            f"{len(sequences)} without block identities, first {untracked[0]}): a model "
            "learns the inputs of one kind; train one for each"
        )
    X, y, groups, is_reference, gates = _training_rows(sequences, input_version)
    sigmas = [f * np.sqrt(X.shape[1]) for f in sigma_factors]
    loo = LSSVMClassifierCV(gammas=tuple(gammas), sigmas=sigmas).fit(X, y)
    grouped = grouped_cv_errors(
        X, y, groups, gammas=gammas, sigmas=sigmas, n_splits=OPERATING_FOLDS
    )
    # Ties (frequent: errors are counts) go to the smaller leave-one-out error.
    order = np.lexsort((loo.loo_scores_.ravel(), grouped.ravel()))
    w, g = np.unravel_index(order[0], grouped.shape)
    w_loo = int(np.argmin(np.abs(np.asarray(sigmas) - loo.sigma_)))
    g_loo = int(np.argmin(np.abs(np.asarray(gammas) - loo.gamma_)))
    if selection == "grouped":
        chosen = (w, g)
        estimator: Any = LSSVMClassifier(gamma=float(gammas[g]), sigma=float(sigmas[w]))
        estimator.fit(X, y)
    else:
        chosen, estimator = (w_loo, g_loo), loo
    gamma, sigma = float(gammas[chosen[1]]), float(sigmas[chosen[0]])
    decisions = out_of_site_decisions(estimator, X, y, groups, gamma=gamma, sigma=sigma)
    # The reference epoch is the site's zero (every input 0) and never alarmed: leave it out
    # of the calibration, as the evaluation leaves it out of the false-alarm rate.
    keep = ~is_reference
    point = operating_point(
        decisions[keep], estimator.classes_, y[keep], target=false_alarm_target, gates=gates[keep]
    )
    counts = {labels.State(s).label: int((y == s).sum()) for s in np.unique(y)}
    info = {
        "sequences": len(sequences),
        "epochs": len(y),
        "epochs_per_state": counts,
        "selection": selection,
        "gamma": gamma,
        "sigma": sigma,
        "loo_error": float(loo.loo_scores_[chosen]),
        "grouped_error": float(grouped[chosen]),
        "loo_point": {
            "gamma": float(loo.gamma_),
            "sigma": float(loo.sigma_),
            "loo_error": float(loo.best_score_),
            "grouped_error": float(grouped[w_loo, g_loo]),
        },
        "grouped_point": {
            "gamma": float(gammas[g]),
            "sigma": float(sigmas[w]),
            "loo_error": float(loo.loo_scores_[w, g]),
            "grouped_error": float(grouped[w, g]),
        },
    }
    return LearnedModel(
        estimator,
        name=name,
        input_names=INPUT_SETS[input_version],
        input_version=input_version,
        info=info,
        operating_point=point,
        gate=GATE,
        block_tracking=kinds[0] if kinds else "tracked",
    )


def _label_definition() -> dict[str, float]:
    return {
        "collapse_crown": labels.COLLAPSE_CROWN,
        "damage_crown": labels.DAMAGE_CROWN,
        "damage_broken": labels.DAMAGE_BROKEN,
        "imminent_growth": labels.IMMINENT_GROWTH,
    }


def model_document(model: LearnedModel) -> dict[str, Any]:
    """The model file's JSON document (see :mod:`gprwarn.learn.predict`), checksummed.

    The estimator's part is what :func:`gprwarn.lssvm.save_model` writes (so the
    LS-SVM's own rules decide what a fitted estimator is), its arrays packed.

    Raises
    ------
    ValueError
        When a value is not plain finite data.
    """
    from gprwarn.lssvm.io import model_document as lssvm_document

    # Through JSON and back, as a saved LS-SVM file would be read: the document
    # then holds exactly the values a file does.
    lssvm = json.loads(json.dumps(lssvm_document(model.estimator), allow_nan=False))
    document: dict[str, Any] = {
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
        "gate": model.gate,
        "block_tracking": model.block_tracking,
        "lssvm": {
            "estimator": lssvm["estimator"],
            "params": lssvm["params"],
            "fitted": {k: pack(v) for k, v in lssvm["fitted"].items()},
        },
    }
    document["checksum"] = checksum(document)  # raises ValueError on a non-finite value
    return document


def save_learned_model(model: LearnedModel, path: str | os.PathLike[str]) -> None:
    """Write the model file (plain JSON, see :mod:`gprwarn.learn.predict`), atomically."""
    write_json_object(path, model_document(model))


def _plain(value: Any) -> Any:
    return value.tolist() if isinstance(value, np.ndarray) else value


def load_learned_model(path: str | os.PathLike[str], *, full: bool = False) -> LearnedModel:
    """Read a model file written by :func:`save_learned_model`.

    Parameters
    ----------
    full
        Also rebuild the scikit-learn estimator through
        :func:`gprwarn.lssvm.load_model` (to refit or inspect it; the LS-SVM's
        own checks of every fitted field run too). By default the model's
        estimator is an :class:`~gprwarn.learn.predict.RBFPredictor`, which
        needs numpy only: what ``ingest`` uses.

    Raises
    ------
    LearnedModelError
        When the file is missing, malformed or edited, or its inputs are not
        the ones this gprwarn computes (another input version).
    gprwarn.lssvm.ModelFileError
        With ``full``, when the LS-SVM refuses the estimator's part.
    """
    model = read_model(path)
    if not full:
        return model
    from gprwarn.lssvm.io import model_from_document

    file = str(path)
    part = read_document(path)["lssvm"]
    lssvm: dict[str, Any] = {
        "format": "gprwarn.lssvm",
        "format_version": 1,
        "estimator": part["estimator"],
        "params": part["params"],
        "fitted": {k: _plain(unpack(file, k, v)) for k, v in part["fitted"].items()},
    }
    # The LS-SVM's own checks run on the estimator's part, under its own checksum: the
    # learned file's checksum already vouches for the content.
    lssvm["checksum"] = checksum(lssvm)
    model.estimator = model_from_document(lssvm, file)
    return model
