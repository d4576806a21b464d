"""How many more surveys until a site goes red: its forecast from its own stored history.

Three methods answer "at this rate, when does this site reach CRITICAL?",
each from what the store keeps of the site's epochs:

``lssvm``
    The features the warning reads (:data:`FORECAST_FEATURES`) forecast a few
    epochs ahead, with intervals, by :class:`gprwarn.forecast.FeatureForecaster`
    (per-feature LS-SVM on the changes). The predicted epochs are appended to
    the history as observations and judged by the site's own rules
    (:func:`gprwarn.site.assess.site_rules`: the core's and its learned model),
    so the level a future epoch implies is the level ingest would give it.
    The first predicted CRITICAL is the answer; the pessimistic path (the
    longest H1 bar at its lower bound, the H1 count at its upper one) and the
    optimistic path give its range.
``inverse_velocity``
    Fukuzono's method on the movement channel: the ring's convergence towards
    the opening (``move_convergence``, stored per epoch) gives a velocity per
    epoch; over the accelerating window, ``1/v`` falls linearly in time and
    its zero is the time of failure (:func:`inverse_velocity`). It refuses
    where the velocity is within its noise or is not accelerating.
``naive``
    Every feature carried on by its last change; the same rules judge the
    path. A baseline, with no range.

``combination``
    The earlier of the LS-SVM's and the inverse velocity's answers where both
    give one (a warning should not wait for the slower of two estimates),
    else whichever gives one.

The shipped answer, ``critical_in``, is one of them (:data:`SHIPPED`), the one
with the smallest error on the training campaign; the figures of every method
on the held-out campaign are in docs/EVALUATION.md.

The features are forecast as stored, except the longest H1 bar: an epoch
that missed blocks is compared with the reference on the same blocks, so its
raw length jumps with every missed block. It is forecast as the length on
the reference's own blocks that gives the epoch's drop,
``L_ref (1 - drop)`` (on an untracked site, whose drop is read on the bar's
death, as the death ``D_ref (1 - drop)``: :func:`gprwarn.core.reference_measure`), and a
predicted epoch is judged with the whole
reference (its uncertainty, missing blocks, same-blocks noise and movement
are the last epoch's).

Only numpy, scipy and the forecaster; nothing here reads a file. The store is
read and written by :func:`site_forecast` and :func:`store_forecast`.
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from gprwarn.core import (
    SAME_BLOCKS_DROP_STD,
    Level,
    Observation,
    Reference,
    Rule,
    WarningSettings,
    drop_band,
    evaluate,
    hold,
    observe,
    reference_measure,
    relative_drop,
)
from gprwarn.forecast import FeatureForecaster, min_epochs
from gprwarn.site.status import FORECAST_VERSION, PENDING, current_forecast
from gprwarn.store import EpochSummary, Store

FloatArray = npt.NDArray[np.float64]

#: Epochs ahead a forecast looks by default (ingest stores this many).
DEFAULT_STEPS = 5
#: The features the rules and the learned model read, forecast by the LS-SVM.
FORECAST_FEATURES: tuple[str, ...] = (
    "h1_longest_length",
    "h1_count",
    "h1_length_sum",
    "h0_finite_length_mean",
)
#: Lags of the forecaster; it needs ``min_epochs(LAGS)`` epochs (6).
LAGS = 2
#: Nominal coverage of every interval and range.
COVERAGE = 0.9
#: Epochs of a site's history the LS-SVM learns from, the latest ones. Its fits grow
#: as the cube of the history, so a site surveyed for years would pay seconds at every
#: ingest (docs/MONITORING.md), for a model of the last two changes that the recent
#: regime serves best anyway. Every campaign sequence is shorter: there it sees all.
LSSVM_HISTORY = 64
#: A velocity is movement, not noise, beyond this many of its standard deviations.
VELOCITY_Z = 2.0
#: Fewest velocities the inverse-velocity line is fitted on.
MIN_VELOCITIES = 3
#: The methods, in the order they are shown.
METHODS: tuple[str, ...] = ("lssvm", "inverse_velocity", "naive", "combination")
#: What ``critical_in`` is taken from: the method with the smallest mean absolute
#: error on the training campaign (docs/EVALUATION.md): the naive last trend,
#: since the LS-SVM needs more epochs than most sites have between amber and red.
SHIPPED = "naive"


def _z(coverage: float = COVERAGE) -> float:
    from scipy.stats import norm

    return float(norm.ppf(0.5 + coverage / 2))


# ---------------------------------------------------------------- inverse velocity


@dataclass(frozen=True)
class InverseVelocity:
    """Fukuzono's linear inverse-velocity fit and what it says of the time of failure.

    Attributes
    ----------
    failure
        The clock value at which ``1/v`` reaches zero (None when refused).
    low, high
        Its range at the nominal coverage (delta method on the fit's covariance).
    velocity
        The latest velocity (clock units: metres per epoch or per day).
    noise
        The velocity's noise standard deviation at the latest epoch.
    window
        Velocities the line was fitted on (0 when refused).
    reason
        Why this answer, or why none.
    """

    failure: float | None
    low: float | None
    high: float | None
    velocity: float | None
    noise: float | None
    window: int
    reason: str


def inverse_velocity(
    clock: npt.ArrayLike,
    displacement: npt.ArrayLike,
    noise: npt.ArrayLike,
    *,
    z_velocity: float = VELOCITY_Z,
    min_velocities: int = MIN_VELOCITIES,
    coverage: float = COVERAGE,
) -> InverseVelocity:
    """Time of failure by linear inverse velocity (Fukuzono 1985).

    The velocity between consecutive measurements is
    ``v_i = (x_i - x_{i-1}) / (t_i - t_{i-1})``, at ``t_i``. Its noise:
    ``noise[i]`` is the standard deviation of one measurement of ``x``
    against a fixed reference (for the ring's convergence
    ``s sqrt(1/k + g)``, ``s = sqrt(2) sigma``, :mod:`gprwarn.movement`); the
    reference's share cancels in a difference and the two epochs' own shares
    add, so the difference has about the standard deviation of one
    measurement, ``sqrt((noise_i**2 + noise_{i-1}**2) / 2)``, over the time
    step.

    The accelerating window is the trailing run of velocities beyond
    ``z_velocity`` of their noise, from its slowest velocity on. On it
    ``1/v = a + b t`` is fitted by weighted least squares, each point weighted
    by its variance ``noise_v**2 / v**4`` (first order), the covariance scaled
    up by the residuals' reduced chi-square where that exceeds 1. Failure at
    ``t_f = -a / b``.

    Refused (``failure`` None, the reason saying why): fewer than
    ``min_velocities`` velocities in the window (the latest velocity within
    noise, or the movement only just beyond it), or ``b`` not below zero by
    more than ``z_velocity`` of its standard error (not accelerating: a
    constant velocity never fails by this method's reading).

    Parameters
    ----------
    clock
        Times of the measurements, increasing (epochs, or days).
    displacement
        The movement at each (metres; positive towards failure), finite.
    noise
        Standard deviation of each measurement, > 0.
    """
    t = np.asarray(clock, dtype=np.float64)
    x = np.asarray(displacement, dtype=np.float64)
    sd = np.asarray(noise, dtype=np.float64)
    if not (t.shape == x.shape == sd.shape) or t.ndim != 1:
        raise ValueError("clock, displacement and noise must be 1-D of one length")
    if len(t) < 2:
        return InverseVelocity(None, None, None, None, None, 0, "too few epochs with movement")
    dt = np.diff(t)
    if np.any(dt <= 0):
        raise ValueError("clock must increase")
    v = np.diff(x) / dt
    sv = np.sqrt((sd[1:] ** 2 + sd[:-1] ** 2) / 2) / dt
    tv = t[1:]

    def refused(window: int, reason: str) -> InverseVelocity:
        return InverseVelocity(None, None, None, float(v[-1]), float(sv[-1]), window, reason)

    significant = v > z_velocity * sv
    if not significant[-1]:
        return refused(
            0, f"velocity within noise ({v[-1]:.3g} against a noise of {sv[-1]:.3g} per unit)"
        )
    start = len(v) - 1
    while start > 0 and significant[start - 1]:
        start -= 1
    start += int(np.argmin(v[start:]))
    window = slice(start, len(v))
    n = len(v) - start
    if n < min_velocities:
        return refused(
            n,
            f"accelerating window too short ({n} velocities beyond noise, "
            f"{min_velocities} needed)",
        )
    y = 1.0 / v[window]
    w = v[window] ** 4 / sv[window] ** 2
    A = np.column_stack([np.ones(n), tv[window]])
    info = A.T @ (A * w[:, None])
    cov = np.linalg.inv(info)
    a, b = cov @ (A.T @ (w * y))
    resid = y - (a + b * tv[window])
    if n > 2:
        chi2 = float(np.sum(w * resid**2)) / (n - 2)
        cov = cov * max(chi2, 1.0)
    se_b = math.sqrt(cov[1, 1])
    if not b < -z_velocity * se_b:
        return refused(
            n, f"not accelerating (1/v slope {b:.3g} per unit, standard error {se_b:.3g})"
        )
    failure = -a / b
    grad = np.array([-1.0 / b, a / b**2])
    sd_f = math.sqrt(float(grad @ cov @ grad))
    half = _z(coverage) * sd_f
    return InverseVelocity(
        float(failure),
        float(failure - half),
        float(failure + half),
        float(v[-1]),
        float(sv[-1]),
        n,
        f"1/v falls linearly over the last {n} velocities",
    )


def _movement_series(
    history: Sequence[Observation],
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """(epoch index, time in days, convergence, its noise) of the usable movement epochs."""
    index, days, conv, noise = [], [], [], []
    for i, obs in enumerate(history):
        m = obs.movement
        if m.get("move_unusable") != 0:
            continue
        c, cz = (
            float(m.get("move_convergence", math.nan)),
            float(m.get("move_convergence_z", math.nan)),
        )
        if not (math.isfinite(c) and math.isfinite(cz)) or c == 0 or cz == 0:
            continue
        index.append(float(i))
        days.append(obs.time_ns / 86400e9)
        conv.append(c)
        noise.append(abs(c / cz))  # the z's own denominator: s sqrt(1/k + g)
    return (np.array(index), np.array(days), np.array(conv), np.array(noise))


# ---------------------------------------------------------------- the feature forecast


def _drop_measure(reference: Reference, obs: Observation) -> float:
    """The hole measure on the reference's own blocks that gives this epoch's drop."""
    return reference_measure(reference) * (1.0 - relative_drop(reference, obs))


def _feature_matrix(reference: Reference, history: Sequence[Observation]) -> FloatArray:
    rows = []
    for obs in history:
        row = [_drop_measure(reference, obs)]
        row += [float(obs.features.get(k, math.nan)) for k in FORECAST_FEATURES[1:]]
        rows.append(row)
    return np.array(rows, dtype=np.float64)


def _future(
    reference: Reference, last: Observation, values: FloatArray, time_ns: int
) -> Observation:
    """A predicted epoch as the rules see it: forecast features, the rest the last epoch's.

    The first forecast feature is the hole measure (:func:`gprwarn.core.reference_measure`); on an
    untracked site it is the bar's death, so the predicted epoch keeps the last
    epoch's birth and its length is the rest, which gives the rules that death.
    """
    features = {k: float(v) for k, v in zip(FORECAST_FEATURES, values, strict=True)}
    if not reference.tracked:
        birth = float(last.features.get("h1_longest_birth", math.nan))
        birth = birth if math.isfinite(birth) else 0.0  # the hole had closed: death is length
        features["h1_longest_birth"] = birth
        features["h1_longest_length"] = float(values[0]) - birth
    same = last.features.get(SAME_BLOCKS_DROP_STD)
    if same is not None:
        features[SAME_BLOCKS_DROP_STD] = float(same)
    return Observation(
        time_ns=time_ns,
        features=features,
        sigma=last.sigma,
        n_missing=last.n_missing,
        n_region=last.n_region,
        movement=dict(last.movement),
    )


def _levels(
    rules: Sequence[Rule],
    reference: Reference,
    history: Sequence[Observation],
    path: FloatArray,
    level_now: Level,
) -> list[Level]:
    """The levels the rules give each predicted epoch of ``path`` after ``history``."""
    step_ns = _step_ns(history)
    future = [
        _future(reference, history[-1], row, history[-1].time_ns + (h + 1) * step_ns)
        for h, row in enumerate(path)
    ]
    seen = [*history, *future]
    out, previous = [], level_now
    for i in range(len(history), len(seen)):
        verdict = hold(evaluate(rules, reference, seen, i), previous)
        out.append(verdict.level)
        previous = verdict.level
    return out


def _step_ns(history: Sequence[Observation]) -> int:
    times = [o.time_ns for o in history]
    if len(times) < 2:
        return 0
    return int(np.median(np.diff(times)))


def _first_critical(levels: Sequence[Level]) -> int | None:
    return next((h + 1 for h, lv in enumerate(levels) if lv == Level.CRITICAL), None)


def _hold_last(matrix: FloatArray, steps: int) -> FloatArray:
    """Each column's last finite value repeated (NaN where it has none)."""
    out = np.full((steps, matrix.shape[1]), np.nan)
    for j in range(matrix.shape[1]):
        finite = np.flatnonzero(np.isfinite(matrix[:, j]))
        if finite.size:
            out[:, j] = matrix[finite[-1], j]
    return out


@dataclass(frozen=True)
class _Paths:
    point: FloatArray
    low: FloatArray
    high: FloatArray
    chosen: list[str]


def _lssvm_paths(matrix: FloatArray, steps: int) -> _Paths:
    """The forecaster's prediction and bounds from the last :data:`LSSVM_HISTORY` epochs;
    features with a gap there are held at their last value."""
    recent = matrix[-LSSVM_HISTORY:]
    ok = np.all(np.isfinite(recent), axis=0, keepdims=False)
    point, low, high = (_hold_last(matrix, steps) for _ in range(3))
    chosen = ["held (not finite at every epoch)"] * matrix.shape[1]
    if ok.any():
        model = FeatureForecaster(lags=LAGS, coverage=COVERAGE).fit(recent[:, ok])
        p, lo, hi = model.predict(steps, return_interval=True)
        point[:, ok], low[:, ok], high[:, ok] = p, lo, hi
        for j, name in zip(np.flatnonzero(ok), model.chosen_, strict=True):
            chosen[j] = name
    # Every forecast feature is a length, a count or a mean of lengths: none is negative
    # (a hole measure of 0 is a hole that has closed, a drop of 100 %).
    return _Paths(np.maximum(point, 0.0), np.maximum(low, 0.0), np.maximum(high, 0.0), chosen)


def _naive_path(matrix: FloatArray, steps: int) -> FloatArray:
    """Every feature carried on by its last change."""
    change = matrix[-1] - matrix[-2]
    h = np.arange(1, steps + 1)[:, None]
    out = matrix[-1][None, :] + h * change[None, :]
    held = ~np.isfinite(out)
    out[held] = _hold_last(matrix, steps)[held]
    return np.maximum(out, 0.0)  # as the LS-SVM's paths: no feature is negative


#: Which bound of each feature makes the drop rules' reading worse (True: the lower).
_WORSE_LOW = {"h1_longest_length": True, "h1_count": False}


def _bound_path(paths: _Paths, pessimistic: bool) -> FloatArray:
    out = paths.point.copy()
    for j, name in enumerate(FORECAST_FEATURES):
        if name in _WORSE_LOW:
            lower = _WORSE_LOW[name] == pessimistic
            out[:, j] = (paths.low if lower else paths.high)[:, j]
    return out


def _method(
    name: str,
    critical_in: int | None,
    low: int | None,
    high: int | None,
    reason: str,
    **extra: Any,
) -> dict[str, Any]:
    return {
        "method": name,
        "critical_in": critical_in,
        "low": low,
        "high": high,
        "reason": reason,
        **extra,
    }


def _ceil_ahead(value: float) -> int:
    """Epochs ahead of the first epoch at or after ``value`` epochs from now (>= 1)."""
    return max(1, math.ceil(value - 1e-9))


def _inverse_velocity_method(history: Sequence[Observation], steps: int) -> dict[str, Any]:
    index, days, conv, noise = _movement_series(history)
    if len(index) < MIN_VELOCITIES + 1:
        return _method(
            "inverse_velocity",
            None,
            None,
            None,
            f"too few epochs with usable movement ({len(index)}, {MIN_VELOCITIES + 1} needed)",
            velocity=None,
            velocity_noise=None,
            failure_in_days=None,
        )
    now = float(len(history) - 1)
    fit = inverse_velocity(index, conv, noise)
    real = inverse_velocity(days, conv, noise) if np.all(np.diff(days) > 0) else None
    in_days = None
    if real is not None and real.failure is not None:
        in_days = real.failure - history[-1].time_ns / 86400e9
    extra = {
        "velocity": fit.velocity,
        "velocity_noise": fit.noise,
        "velocity_unit": "m/epoch",
        "failure_in_days": in_days,
    }
    if fit.failure is None:
        return _method("inverse_velocity", None, None, None, fit.reason, **extra)
    assert fit.low is not None and fit.high is not None
    ahead = fit.failure - now
    reason = (
        f"{fit.reason}: 1/v reaches 0 {ahead:.1f} epochs after the latest "
        f"(velocity {1000 * (fit.velocity or 0):.1f} mm/epoch, noise "
        f"{1000 * (fit.noise or 0):.1f})"
    )
    return _method(
        "inverse_velocity",
        _ceil_ahead(ahead),
        _ceil_ahead(fit.low - now),
        _ceil_ahead(fit.high - now),
        reason,
        **extra,
    )


def _within(value: int | None, steps: int) -> int | None:
    return value if value is not None and value <= steps else None


def _combine(methods: Mapping[str, dict[str, Any]], steps: int) -> tuple[dict[str, Any], str]:
    """The combination: the earlier of LS-SVM and inverse velocity, and why."""
    ls, iv = methods["lssvm"], methods["inverse_velocity"]
    have = [m for m in (ls, iv) if _within(m["critical_in"], steps) is not None]
    if not have:
        return (
            _method("combination", None, None, None, "not within the horizon"),
            f"neither LS-SVM ({ls['reason']}) nor inverse velocity ({iv['reason']}) "
            f"sees CRITICAL within {steps} epochs",
        )
    best = min(have, key=lambda m: m["critical_in"])
    if len(have) == 2:
        why = (
            f"the earlier of LS-SVM ({ls['critical_in']}) and inverse velocity "
            f"({iv['critical_in']})"
        )
    else:
        other = iv if best is ls else ls
        why = f"{_label(best['method'])} alone: {_label(other['method'])} {other['reason']}"
    return dict(best), why


_LABELS = {
    "lssvm": "LS-SVM",
    "inverse_velocity": "inverse velocity",
    "naive": "naive last trend",
    "combination": "combination",
    "observed": "observed",
}


def _label(method: str) -> str:
    return _LABELS.get(method, method)


def forecast_history(
    reference: Reference,
    history: Sequence[Observation],
    rules: Sequence[Rule],
    *,
    level_now: Level | int,
    steps: int = DEFAULT_STEPS,
    critical_factor: float = 3.0,
) -> dict[str, Any]:
    """The forecast after the last epoch of ``history``, as plain JSON-able data.

    Parameters
    ----------
    reference
        The site's reference.
    history
        Its epochs in time order, as the rules see them.
    rules
        The rules its epochs are judged by (:func:`gprwarn.site.assess.site_rules`).
    level_now
        The stored level of the last epoch (a CRITICAL site has ``critical_in`` 0).
    steps
        Epochs ahead, >= 1.
    critical_factor
        The site's setting, for the critical drop shown beside the forecast.

    Returns
    -------
    dict
        ``version``, ``origin_ns`` (the last epoch's time), ``epochs`` (the
        history's length), ``horizon``, ``level_now``, ``measure``
        (``"length"``, or ``"death"`` on an untracked site: what the feature
        ``h1_longest_length`` of the steps holds, the hole measure on the
        reference's blocks, :func:`gprwarn.core.reference_measure`); ``steps``: one object
        per future epoch (``step``, ``level``, ``level_low`` and
        ``level_high`` of the pessimistic and optimistic paths, ``features``
        name -> ``{"value", "low", "high"}``, ``drop`` likewise,
        ``critical_drop``); ``methods``: one object per :data:`METHODS`
        (``critical_in``, ``low``, ``high``, ``reason``...);
        ``critical_in``, ``low``, ``high`` (epochs ahead, None when not within
        the horizon or not known), ``method`` and ``reason``.
    """
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
    level_now = Level(level_now)
    need = min_epochs(LAGS)
    out: dict[str, Any] = {
        "version": FORECAST_VERSION,
        "origin_ns": history[-1].time_ns if history else None,
        "epochs": len(history),
        "horizon": steps,
        "level_now": level_now.name,
        "measure": "length" if reference.tracked else "death",
        "steps": [],
        "methods": {},
        "critical_in": None,
        "low": None,
        "high": None,
        "method": None,
        "reason": "",
    }
    critical_now = level_now == Level.CRITICAL
    if len(history) < 2:
        if critical_now:
            out.update(critical_in=0, low=0, high=0, method="observed", reason="CRITICAL now")
        else:
            out["reason"] = f"too few epochs ({len(history)} stored, {need} needed)"
        return out
    matrix = _feature_matrix(reference, history)
    methods: dict[str, dict[str, Any]] = {}
    if len(history) >= need:
        out["steps"], methods["lssvm"] = _lssvm_forecast(
            reference, history, rules, matrix, level_now, steps, critical_factor
        )
    else:
        reason = f"too few epochs ({len(history)} stored, {need} needed)"
        methods["lssvm"] = _method("lssvm", None, None, None, reason, models="")
    # Inverse velocity and the naive trend need fewer epochs than the forecaster.
    methods["inverse_velocity"] = _inverse_velocity_method(history, steps)
    naive_levels = _levels(rules, reference, history, _naive_path(matrix, steps), level_now)
    naive = _first_critical(naive_levels)
    methods["naive"] = _method(
        "naive",
        naive,
        None,
        None,
        f"first CRITICAL at step {naive} with every feature carried on by its last change"
        if naive is not None
        else f"no CRITICAL within {steps} epochs with every feature carried on by its last change",
    )
    combined, why = _combine(methods, steps)
    methods["combination"] = {**combined, "method": "combination", "reason": why}
    out["methods"] = methods
    if critical_now:
        # Every method's answer is still shown, beside what was observed.
        out.update(critical_in=0, low=0, high=0, method="observed", reason="CRITICAL now")
        return out
    best = methods[SHIPPED]
    if SHIPPED != "combination":
        why = f"the shipped method (the smallest error on the training campaign): {best['reason']}"
    if best["critical_in"] is None and len(history) < need:
        # Say first what a person can do about it: wait for more surveys.
        why = f"too few epochs ({len(history)} stored, {need} needed) for the LS-SVM; {why}"
    out.update(
        critical_in=_within(best["critical_in"], steps),
        low=best["low"],
        high=best["high"],
        method=SHIPPED,
        reason=why,
    )
    return out


def _lssvm_forecast(
    reference: Reference,
    history: Sequence[Observation],
    rules: Sequence[Rule],
    matrix: FloatArray,
    level_now: Level,
    steps: int,
    critical_factor: float,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The forecast table (one object per future epoch) and the LS-SVM's answer."""
    paths = _lssvm_paths(matrix, steps)
    point_levels = _levels(rules, reference, history, paths.point, level_now)
    worse = _levels(rules, reference, history, _bound_path(paths, True), level_now)
    better = _levels(rules, reference, history, _bound_path(paths, False), level_now)
    band = drop_band(reference, history[-1])
    table = []
    for h in range(steps):
        features = {
            name: {
                "value": _num(paths.point[h, j]),
                "low": _num(paths.low[h, j]),
                "high": _num(paths.high[h, j]),
            }
            for j, name in enumerate(FORECAST_FEATURES)
        }
        length = features["h1_longest_length"]
        drop = {
            key: _drop_of(length[bound], reference)
            for key, bound in (("value", "value"), ("low", "high"), ("high", "low"))
        }
        table.append(
            {
                "step": h + 1,
                "time_ns": history[-1].time_ns + (h + 1) * _step_ns(history),
                "level": point_levels[h].name,
                "level_low": better[h].name,
                "level_high": worse[h].name,
                "features": features,
                "drop": drop,
                "critical_drop": None if band is None else critical_factor * band[1],
            }
        )
    first, low, high = (_first_critical(x) for x in (point_levels, worse, better))
    chosen = ", ".join(f"{n} {c}" for n, c in zip(FORECAST_FEATURES, paths.chosen, strict=True))
    reason = (
        f"first predicted CRITICAL at step {first}"
        if first is not None
        else f"no predicted CRITICAL within {steps} epochs"
    )
    return table, _method("lssvm", first, low, high, reason, models=chosen)


def _drop_of(measure: float | None, reference: Reference) -> float | None:
    return None if measure is None else 1.0 - measure / reference_measure(reference)


def _num(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


# ---------------------------------------------------------------- the store


def site_forecast(store: Store, site_id: str, *, steps: int = DEFAULT_STEPS) -> dict[str, Any]:
    """The forecast of a site from its stored epochs, computed now.

    Raises
    ------
    KeyError
        The site is not in the store or has no epoch.
    """
    site = store.get_reference(site_id)
    summaries = store.summaries(site_id)
    if site is None or not summaries:
        raise KeyError(site_id)
    return _from_summaries(site, summaries, site_id, steps)


def _from_summaries(
    site: tuple[dict[str, Any], dict[str, Any]],
    summaries: Sequence[EpochSummary],
    site_id: str,
    steps: int,
) -> dict[str, Any]:
    from gprwarn.site.assess import site_rules

    reference = Reference.from_dict(site[0])
    settings = WarningSettings.from_dict(site[1])
    history = [observe(s) for s in summaries]
    result = forecast_history(
        reference,
        history,
        site_rules(settings),
        level_now=summaries[-1].level,
        steps=steps,
        critical_factor=settings.critical_factor,
    )
    return {"site_id": site_id, **result}


def stored_forecast(store: Store, site_id: str) -> dict[str, Any] | None:
    """The forecast stored with the site's latest epoch, or None (none, pending or stale)."""
    latest = store.latest([site_id])
    if not latest:
        return None
    return current_forecast(latest[0])


def mark_pending(store: Store, site_id: str) -> str:
    """Mark the site's forecast out of date, inside the transaction that changed its epochs.

    Clears every stored forecast of the site and puts a fresh token on its
    latest epoch; :func:`store_forecast` writes a forecast only while that
    token is still there, so a forecast computed from a history that another
    writer has since changed is never stored. Returns the token.
    """
    token = uuid.uuid4().hex
    latest = store.latest([site_id])
    if latest:
        store.set_forecast(site_id, latest[0].time_ns, {PENDING: token})
    return token


def store_forecast(store: Store, site_id: str, token: str) -> bool:
    """Compute the site's forecast and store it with its latest epoch (after ingest's commit).

    Reads the history outside any transaction, computes (the slow part: the
    write lock is not held), then in a short transaction writes it only if the
    latest epoch still holds ``token`` (:func:`mark_pending`). Returns whether
    it was stored; False means another writer changed the site meanwhile and
    will store its own.
    """
    site = store.get_reference(site_id)
    summaries = store.summaries(site_id)
    if site is None or not summaries or summaries[-1].forecast.get(PENDING) != token:
        return False
    forecast = _from_summaries(site, summaries, site_id, DEFAULT_STEPS)
    with store.transaction(site_id):
        latest = store.latest([site_id])
        if not latest or latest[0].time_ns != summaries[-1].time_ns:
            return False
        if latest[0].forecast.get(PENDING) != token:
            return False
        store.set_forecast(site_id, latest[0].time_ns, forecast)
    return True


def refresh_forecast(store: Store, site_id: str) -> bool:
    """Store the site's forecast if ingest left it pending (:func:`mark_pending`).

    What a batch runs once per changed site after its last file. Returns
    whether a forecast was stored (False: none pending, or another writer's
    newer one pending meanwhile, which that writer stores).
    """
    latest = store.latest([site_id])
    token = latest[0].forecast.get(PENDING) if latest else None
    return token is not None and store_forecast(store, site_id, str(token))


def forecast_of(store: Store, site_id: str, *, steps: int | None = None) -> dict[str, Any]:
    """The forecast ``gprwarn forecast`` shows: the stored one where it answers, else computed.

    The stored forecast (made at ingest, :data:`DEFAULT_STEPS` ahead) answers
    when ``steps`` is None or its horizon; any other ``steps``, or a site whose
    forecast is pending or missing, is computed now. ``source`` says which.

    Raises
    ------
    KeyError
        The site is not in the store or has no epoch.
    """
    stored = stored_forecast(store, site_id)
    if stored is not None and steps in (None, stored.get("horizon")):
        return {**stored, "source": "stored"}
    return {**site_forecast(store, site_id, steps=steps or DEFAULT_STEPS), "source": "computed"}


def forecast_series(
    forecast: Mapping[str, Any], feature: str = "h1_longest_length"
) -> tuple[list[int], list[float | None], list[float | None], list[float | None]]:
    """One feature's forecast as ``(times_ns, value, low, high)``, for a chart's band.

    ``forecast`` as :func:`stored_forecast` or :func:`forecast_of` give it;
    ``feature`` one of :data:`FORECAST_FEATURES`, or ``"drop"`` for the
    relative drop of the longest H1 bar. Empty lists for a forecast without
    steps (too few epochs).
    """
    steps = forecast.get("steps") or []
    rows = [s["drop"] if feature == "drop" else s["features"][feature] for s in steps]
    return (
        [int(s["time_ns"]) for s in steps],
        [r["value"] for r in rows],
        [r["low"] for r in rows],
        [r["high"] for r in rows],
    )
