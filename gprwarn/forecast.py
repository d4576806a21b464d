"""Forecasting a site's topological features a few epochs ahead with LS-SVM regression.

Design
------
Each feature is forecast on its own: a site has a few dozen epochs at most
(the study trains on 16), far too few to learn couplings between fourteen
features, and the features differ in scale and dynamics.

For one feature ``y_0, ..., y_{T-1}`` with changes ``d_t = y_t - y_{t-1}``,
the model predicts the next change from the recent past,

    d_{t+1} = f(d_t, ..., d_{t-lags+1} [, y_t]),

with ``f`` an LS-SVM regressor (:class:`gprwarn.lssvm.LSSVMRegressorCV`).
Predicting *changes* rather than levels matters for extrapolation: a
degrading site leaves the range of levels it was trained on, and an RBF model
far from its data returns its bias, which here is the mean change, that is, a
drift, not a jump back to the training mean.

Candidates, per feature: persistence (change 0) and drift (the mean change),
which need no fit; a damped trend, whose forecast changes shrink
geometrically, ``phi b, phi^2 b, ...`` (Holt's damped trend with the level
fixed to the last observation: the trend ``b`` takes in each observed change
with weight ``beta``; ``(phi, beta)`` on a small grid, chosen by the sum of
squared one-step errors, which for a causal filter are forecasts already), so
that a slowing trend is not carried on at full speed; and the LS-SVM with
the RBF and with the linear kernel, each with and without the current level
as an input, each with its
``(gamma, sigma)`` chosen on a grid by closed-form leave-one-out.

The candidates are scored as forecasts (``score="forward"``, the default):
at each of the last ``window`` origins of the history, each candidate is
refitted on the samples before the origin and predicts the origin's change,
as it will have to predict the epochs after the history. Leave-one-out
residuals (``score="loo"``) are cheaper but look both ways in time: a model
that learnt a collapse's large changes explains the epochs around them well,
then carries them on after the collapse has ended. On a development set of
twelve simulated 20-blast sequences (not the reported samples;
``benchmarks/forecast_selection.py``), choosing by leave-one-out gave the
study protocol's 5-step forecasts 2.7 times the last value's mean relative
error; the forward score over the last 5 origins with the one-standard-error
rule gave 1.09 times, and less than the last value on smooth trends.
``selection="one_se"`` keeps the simplest candidate whose mean squared error
is within one standard error of the smallest, ``"min"`` the smallest; the
default ``"paired"`` takes the one-standard-error choice and keeps it only
if its relative gain over persistence, origin by origin, is more than two
standard errors above zero (``docs/LSSVM.md`` section 4 has the figures that
chose it). Persistence and drift are offered so that the forecaster never
keeps a model that its own score finds worse than a naive one. The paired
rule needs three forward origins (``lags + 7`` epochs): with fewer it keeps
persistence, since two gains cannot show a consistent one. The other rules,
with fewer than two forward origins (fewer than ``lags + 6`` epochs), fall
back on the leave-one-out score.

A multi-step forecast is recursive: each predicted change is appended to the
context and feeds the next step.

Prediction intervals take the scoring errors of the chosen candidate
(forward or leave-one-out) as the one-step errors of a change, treat the
errors of successive steps as independent, so that the level's error after
``h`` steps has standard deviation ``s sqrt(h)`` with ``s`` their RMSE, and return
``prediction +- z s sqrt(h)`` with ``z`` the normal quantile of ``coverage``.
With a dozen training samples this is an approximation, not a guarantee.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from sklearn.base import BaseEstimator
from sklearn.utils.validation import check_is_fitted

from gprwarn.lssvm import LSSVMRegressorCV
from gprwarn.lssvm.cv import DEFAULT_GAMMAS

FloatArray = npt.NDArray[np.float64]

__all__ = ["FeatureForecaster", "min_epochs"]


def min_epochs(lags: int) -> int:
    """The fewest epochs a forecaster with ``lags`` lagged changes can be fitted on.

    ``lags + 1`` epochs give the first input, and three training samples
    (input plus next change) are the least a leave-one-out choice can use.
    """
    return lags + 4


def _inputs(levels: FloatArray, lags: int, use_level: bool) -> FloatArray:
    """Model inputs at every epoch ``t >= lags`` of one series, shape ``(T - lags, p)``."""
    changes = np.diff(levels)
    rows = [changes[lags - 1 - k : len(changes) - k] for k in range(lags)]
    if use_level:
        rows.append(levels[lags:])
    return np.column_stack(rows)


#: Damping factors ``phi`` and trend weights ``beta`` the damped-trend candidate searches.
DAMPINGS: tuple[float, ...] = (0.3, 0.5, 0.7, 0.8, 0.9, 0.95)
TREND_WEIGHTS: tuple[float, ...] = (0.25, 0.5, 1.0)


def _damped_grid(
    dampings: npt.ArrayLike, trend_weights: npt.ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Every ``(phi, beta)`` pair of the damped-trend search, as two flat arrays."""
    phi, beta = np.meshgrid(np.asarray(dampings, float), np.asarray(trend_weights, float))
    return phi.ravel(), beta.ravel()


def _damped_filter(
    changes: FloatArray, phi: FloatArray, beta: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """One-step errors and final trends of the damped trend at every grid point.

    The trend starts at the first change, ``b_0 = d_0``; the forecast of the
    next change is ``phi b_{t-1}``, and the trend then takes in the observed
    change, ``b_t = beta d_t + (1 - beta) phi b_{t-1}`` (Holt's damped trend
    with the level fixed to the last observation). Returns ``errors`` of shape
    ``(len(phi), len(changes) - 1)``, ``errors[:, t - 1] = d_t - phi b_{t-1}``,
    and the trends ``b`` after the last change, shape ``(len(phi),)``.
    """
    trend = np.full(phi.shape, changes[0])
    errors = np.empty((len(phi), len(changes) - 1))
    for t in range(1, len(changes)):
        predicted = phi * trend
        errors[:, t - 1] = changes[t] - predicted
        trend = beta * changes[t] + (1 - beta) * predicted
    return errors, trend


def _damped_choice(errors: FloatArray) -> int:
    """Grid point with the smallest sum of squared one-step errors (the first on ties)."""
    return int(np.argmin(np.sum(errors**2, axis=1)))


def _damped_forward_errors(
    changes: FloatArray, phi: FloatArray, beta: FloatArray, origins: Sequence[int]
) -> FloatArray:
    """One-step errors of the damped trend at the given change indices, chosen on the past.

    At origin ``i`` the grid point is the one whose one-step errors on the
    changes before ``i`` have the smallest sum of squares; its forecast of
    change ``i`` is then scored. The filter is causal, so one pass gives every
    origin's forecasts.
    """
    errors, _ = _damped_filter(changes, phi, beta)
    out = np.empty(len(origins))
    for k, i in enumerate(origins):
        pick = _damped_choice(errors[:, : i - 1]) if i > 1 else 0
        out[k] = errors[pick, i - 1]
    return out


def _damped_path(changes: FloatArray, phi: float, beta: float, steps: int) -> FloatArray:
    """Cumulative forecast changes ``b (phi + ... + phi^h)``, h = 1 ... ``steps``."""
    _, trend = _damped_filter(changes, np.array([phi]), np.array([beta]))
    return trend[0] * np.cumsum(phi ** np.arange(1, steps + 1))


def _forward_errors(
    levels: FloatArray,
    lags: int,
    candidate: str,
    gammas: Sequence[float],
    sigmas: Sequence[float] | None,
    window: int,
    dampings: npt.ArrayLike = DAMPINGS,
    trend_weights: npt.ArrayLike = TREND_WEIGHTS,
) -> FloatArray:
    """One-step errors of a candidate refitted at each of the last ``window`` origins.

    ``candidate`` is one of the names of ``chosen_``. Sample ``r`` is the
    change after epoch ``r + lags``; the origins are the last ``window`` of
    ``r = 3 ... n - 1`` (three samples are the fewest a fit is made on).
    """
    kernel, _, level = candidate.partition("+")
    target = np.diff(levels)[lags:]
    X = _inputs(levels, lags, level == "level")[:-1]
    origins = range(max(3, len(target) - window), len(target))
    if candidate == "damped":
        grid = _damped_grid(dampings, trend_weights)
        return _damped_forward_errors(np.diff(levels), *grid, [lags + r for r in origins])
    errors = np.empty(len(origins))
    for i, r in enumerate(origins):
        if candidate == "persistence":
            predicted = 0.0
        elif candidate == "drift":
            predicted = target[:r].mean()
        else:
            model = LSSVMRegressorCV(gammas=gammas, sigmas=sigmas, kernel=kernel)
            predicted = float(model.fit(X[:r], target[:r]).predict(X[r : r + 1])[0])
        errors[i] = target[r] - predicted
    return errors


#: How many standard errors of the paired gain over persistence the ``"paired"`` rule asks for.
PAIRED_MARGIN = 2.0

#: The fewest scoring origins on which the ``"paired"`` rule lets a candidate beat persistence.
#: Two gains give their spread one degree of freedom, so two similar gains pass any margin;
#: on the training campaign's 8-epoch histories (two origins) the rule was worse than the last
#: value on three of the four studied features (docs/LSSVM.md, section 4).
PAIRED_MIN_ORIGINS = 3


def _select(residuals: list[FloatArray], rule: str, baseline: int | None = None) -> int:
    """Index of the chosen candidate, given each one's scoring errors.

    The one-standard-error rule (``"one_se"``): the first (simplest) candidate
    whose mean squared error is within one standard error of the smallest
    one. With a dozen samples the winner's score is optimistic (it won a
    search over hundreds of grid points), and a single jump of the feature
    dominates every score; the rule then prefers the simpler explanation.

    ``"paired"`` takes the one-standard-error choice and keeps it only if it
    beats the ``baseline`` candidate (persistence) origin by origin. Every
    candidate is scored at the same origins, so the comparison is paired: at
    origin ``i`` the relative gain is ``1 - e_i^2 / p_i^2`` (``e`` the
    choice's error, ``p`` the baseline's), and their mean must exceed
    ``PAIRED_MARGIN`` standard errors of the gains. Relative, so that the
    early origins of a slowing trend, where every error is larger, do not
    outweigh the late ones; paired, so that two or three origins with one
    lucky forecast do not make a trend. Without a baseline it is
    ``"one_se"``.
    """
    scores = np.array([np.mean(r**2) for r in residuals])
    best = int(np.argmin(scores))
    if rule == "min":
        return best
    squares = residuals[best] ** 2
    se = float(np.std(squares, ddof=1) / np.sqrt(len(squares))) if len(squares) > 1 else 0.0
    pick = int(np.flatnonzero(scores <= scores[best] + se)[0])
    if rule == "paired" and baseline is not None and pick != baseline:
        base, mine = residuals[baseline] ** 2, residuals[pick] ** 2
        if len(base) < PAIRED_MIN_ORIGINS or np.any((base == 0) & (mine > 0)):
            return baseline  # too few origins, or an error where persistence was exact
        gain = 1.0 - np.divide(mine, base, out=np.ones_like(mine), where=base > 0)
        spread = float(np.std(gain, ddof=1) / np.sqrt(len(gain)))
        if not gain.mean() > PAIRED_MARGIN * spread:
            return baseline
    return pick


class FeatureForecaster(BaseEstimator):
    """Forecast every feature of a site's history with a per-feature LS-SVM on changes.

    Parameters
    ----------
    lags : int, default=2
        Number of past changes the model sees.
    gammas : sequence of float, default=DEFAULT_GAMMAS
        Regularisation grid of every candidate.
    sigmas : sequence of float or None, default=None
        RBF widths (standardised units); None: the LS-SVM default grid.
    kernels : sequence of {"rbf", "linear"}, default=("rbf", "linear")
        Kernels of the candidates.
    use_level : {"auto", True, False}, default="auto"
        Whether the current level is an input; "auto" tries both.
    coverage : float, default=0.9
        Nominal coverage of the prediction intervals, in (0, 1).
    naive : bool, default=True
        Also offer the candidates that are not an LS-SVM: persistence (change
        0), drift (the mean change) and, with ``damped``, the damped trend.
    score : {"forward", "loo"}, default="forward"
        How candidates are scored: one-step forecast errors from the last
        ``window`` origins of the history, each candidate refitted on the
        samples before its origin ("forward"), or closed-form leave-one-out
        residuals over the whole history ("loo", several times cheaper).
    window : int, default=5
        Number of origins of the forward score (the most recent ones), >= 2.
    selection : {"paired", "one_se", "min"}, default="paired"
        "one_se": the simplest candidate whose mean squared error is within
        one standard error of the smallest (complexity order: persistence,
        drift, damped, linear, linear+level, rbf, rbf+level). "min": the
        smallest. "paired": the "one_se" choice if its relative gains over
        persistence at the scoring origins, ``1 - e^2 / p^2``, have a mean
        above ``PAIRED_MARGIN`` (2) standard errors, persistence otherwise
        and always with fewer than ``PAIRED_MIN_ORIGINS`` (3) origins (the
        "one_se" choice when ``naive`` is False).
    damped : bool, default=True
        Offer the damped-trend candidate (with ``naive``).
    dampings : sequence of float, default=DAMPINGS
        Damping factors ``phi`` it searches, each in (0, 1).
    trend_weights : sequence of float, default=TREND_WEIGHTS
        Weights ``beta`` of a new change in its trend, each in (0, 1].

    Attributes
    ----------
    n_features_in_ : int
    history_ : ndarray of shape (n_epochs, n_features)
        The training history (the default context of :meth:`predict`).
    models_ : list of LSSVMRegressorCV or None
        The chosen LS-SVM of each feature; None for persistence, drift or
        damped.
    chosen_ : list of str
        The chosen candidate: "persistence", "drift", "damped", "linear",
        "linear+level", "rbf" or "rbf+level".
    drift_ : ndarray of shape (n_features,)
        The constant change of a drift candidate (0.0 otherwise).
    damping_, trend_weight_ : ndarray of shape (n_features,)
        ``phi`` and ``beta`` of a damped candidate (0.0 otherwise).
    use_level_ : ndarray of bool, shape (n_features,)
        Whether it takes the level as an input.
    rmse_ : ndarray of shape (n_features,)
        RMSE of its scoring errors of the one-step change (forward or
        leave-one-out), in feature units: the scale of the intervals.
    """

    def __init__(
        self,
        lags: int = 2,
        gammas: Sequence[float] = DEFAULT_GAMMAS,
        sigmas: Sequence[float] | None = None,
        kernels: Sequence[str] = ("rbf", "linear"),
        use_level: bool | str = "auto",
        coverage: float = 0.9,
        naive: bool = True,
        score: str = "forward",
        window: int = 5,
        selection: str = "paired",
        damped: bool = True,
        dampings: Sequence[float] = DAMPINGS,
        trend_weights: Sequence[float] = TREND_WEIGHTS,
    ) -> None:
        self.lags = lags
        self.gammas = gammas
        self.sigmas = sigmas
        self.kernels = kernels
        self.use_level = use_level
        self.coverage = coverage
        self.naive = naive
        self.score = score
        self.window = window
        self.selection = selection
        self.damped = damped
        self.dampings = dampings
        self.trend_weights = trend_weights

    def _check_history(self, history: npt.ArrayLike, what: str) -> FloatArray:
        values = np.asarray(history, dtype=np.float64)
        if values.ndim != 2:
            raise ValueError(f"{what} must have shape (n_epochs, n_features), got {values.shape}")
        bad = np.argwhere(~np.isfinite(values))
        if bad.size:
            epoch, feature = bad[0]
            raise ValueError(
                f"{what} must be finite: feature {feature} is {values[epoch, feature]} at "
                f"epoch {epoch} ({len(bad)} non-finite value(s) in all); "
                "leave such a feature out of the forecast"
            )
        return values

    def fit(self, history: npt.ArrayLike, y: None = None) -> FeatureForecaster:
        """Fit one change model per feature.

        Parameters
        ----------
        history : array-like of shape (n_epochs, n_features)
            Feature values per epoch, epochs in time order, all finite.
        y : ignored

        Returns
        -------
        self

        Raises
        ------
        ValueError
            With fewer than ``min_epochs(lags)`` epochs (6 for ``lags=2``), a
            non-finite value, or bad parameters.
        """
        if not isinstance(self.lags, int | np.integer) or self.lags < 1:
            raise ValueError(f"lags must be an integer >= 1, got {self.lags!r}")
        if not 0 < self.coverage < 1:
            raise ValueError(f"coverage must be in (0, 1), got {self.coverage!r}")
        if self.selection not in ("paired", "one_se", "min"):
            raise ValueError(
                f"selection must be 'paired', 'one_se' or 'min', got {self.selection!r}"
            )
        if self.score not in ("forward", "loo"):
            raise ValueError(f"score must be 'forward' or 'loo', got {self.score!r}")
        if not isinstance(self.window, int | np.integer) or self.window < 2:
            raise ValueError(f"window must be an integer >= 2, got {self.window!r}")
        if self.use_level not in ("auto", True, False):
            raise ValueError(f"use_level must be 'auto', True or False, got {self.use_level!r}")
        dampings = np.asarray(self.dampings, dtype=np.float64)
        trend_weights = np.asarray(self.trend_weights, dtype=np.float64)
        if self.damped and (
            dampings.ndim != 1 or not dampings.size or not np.all((dampings > 0) & (dampings < 1))
        ):
            raise ValueError(f"dampings must be values in (0, 1), got {self.dampings!r}")
        if self.damped and (
            trend_weights.ndim != 1
            or not trend_weights.size
            or not np.all((trend_weights > 0) & (trend_weights <= 1))
        ):
            raise ValueError(f"trend_weights must be values in (0, 1], got {self.trend_weights!r}")
        kernels = tuple(self.kernels)
        if not kernels or not set(kernels) <= {"rbf", "linear"}:
            raise ValueError(
                f"kernels must be a non-empty subset of ('rbf', 'linear'), got {kernels}"
            )
        values = self._check_history(history, "history")
        n_epochs, n_features = values.shape
        need = min_epochs(self.lags)
        if n_epochs < need:
            raise ValueError(
                f"FeatureForecaster with lags={self.lags} needs at least {need} epochs, "
                f"got {n_epochs}: too few epochs to learn from"
            )
        levels_options = (False, True) if self.use_level == "auto" else (bool(self.use_level),)
        self.models_: list[LSSVMRegressorCV | None] = []
        self.chosen_: list[str] = []
        drift = np.zeros(n_features)
        damping = np.zeros(n_features)
        trend_weight = np.zeros(n_features)
        grid = _damped_grid(dampings, trend_weights) if self.naive and self.damped else None
        use_level = np.zeros(n_features, dtype=bool)
        rmse = np.zeros(n_features)
        # Forward origins: the last `window` of samples 3 ... n - 1 (n = n_epochs - lags - 1).
        origins = min(n_epochs - self.lags - 4, self.window)
        # Too short a history for the paired rule to see a consistent gain: persistence,
        # without fitting what could not be chosen (and not the leave-one-out fallback,
        # which looks both ways in time).
        persistence_only = (
            self.naive
            and self.selection == "paired"
            and self.score == "forward"
            and origins < PAIRED_MIN_ORIGINS
        )
        for j in range(n_features):
            # sample t: inputs at epoch t, target the change to epoch t + 1
            target = np.diff(values[:, j])[self.lags :]
            n = len(target)
            if persistence_only:
                self.models_.append(None)
                self.chosen_.append("persistence")
                rmse[j] = np.sqrt(np.mean(target**2))
                continue
            # (name, model, level input, leave-one-out residuals), simplest first
            candidates: list[tuple[str, LSSVMRegressorCV | None, bool, FloatArray]] = []
            if self.naive:
                candidates.append(("persistence", None, False, target))
                candidates.append(("drift", None, False, (target - target.mean()) * n / (n - 1)))
            if grid is not None:
                # its in-sample one-step errors are forecasts already (the filter is causal)
                errors, _ = _damped_filter(np.diff(values[:, j]), *grid)
                damped_pick = _damped_choice(errors)
                candidates.append(("damped", None, False, errors[damped_pick, self.lags - 1 :]))
            for kernel in kernels:
                for with_level in levels_options:
                    X = _inputs(values[:, j], self.lags, with_level)[:-1]
                    model = LSSVMRegressorCV(gammas=self.gammas, sigmas=self.sigmas, kernel=kernel)
                    model.fit(X, target)
                    name = kernel + ("+level" if with_level else "")
                    candidates.append((name, model, with_level, model.loo_residuals_))
            scores = [c[3] for c in candidates]
            if self.score == "forward" and n - 3 >= 2:
                scores = [
                    _forward_errors(
                        values[:, j],
                        self.lags,
                        c[0],
                        self.gammas,
                        self.sigmas,
                        self.window,
                        dampings,
                        trend_weights,
                    )
                    for c in candidates
                ]
            pick = _select(scores, self.selection, 0 if self.naive else None)
            name, chosen, with_level, _ = candidates[pick]
            residuals = scores[pick]
            self.models_.append(chosen)
            self.chosen_.append(name)
            drift[j] = target.mean() if name == "drift" else 0.0
            if name == "damped" and grid is not None:
                damping[j], trend_weight[j] = grid[0][damped_pick], grid[1][damped_pick]
            use_level[j] = with_level
            rmse[j] = np.sqrt(np.mean(residuals**2))
        self.drift_ = drift
        self.damping_ = damping
        self.trend_weight_ = trend_weight
        self.use_level_ = use_level
        self.rmse_ = rmse
        self.history_ = values
        self.n_features_in_ = n_features
        return self

    def predict(
        self,
        steps: int,
        *,
        context: npt.ArrayLike | None = None,
        return_interval: bool = False,
    ) -> FloatArray | tuple[FloatArray, FloatArray, FloatArray]:
        """Forecast the next ``steps`` epochs after the end of ``context``.

        Parameters
        ----------
        steps : int
            How many epochs ahead, >= 1.
        context : array-like of shape (n_epochs, n_features), optional
            The observed history to forecast from, with at least ``lags + 1``
            epochs; default the training history. Passing a longer history
            than the training one gives rolling forecasts from a fixed model.
        return_interval : bool, default=False
            Also return the lower and upper prediction bounds.

        Returns
        -------
        prediction : ndarray of shape (steps, n_features)
        lower, upper : ndarray of shape (steps, n_features)
            Only with ``return_interval``.
        """
        from scipy.stats import norm

        check_is_fitted(self, "models_")
        if not isinstance(steps, int | np.integer) or steps < 1:
            raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
        values = self.history_ if context is None else self._check_history(context, "context")
        if values.shape[1] != self.n_features_in_:
            raise ValueError(
                f"context has {values.shape[1]} features, the forecaster was fitted on "
                f"{self.n_features_in_}"
            )
        if len(values) < self.lags + 1:
            raise ValueError(f"context needs at least lags + 1 = {self.lags + 1} epochs")
        out = np.empty((steps, self.n_features_in_))
        for j, model in enumerate(self.models_):
            if self.chosen_[j] == "damped":
                path = _damped_path(
                    np.diff(values[:, j]), self.damping_[j], self.trend_weight_[j], steps
                )
                out[:, j] = values[-1, j] + path
                continue
            if model is None:  # persistence or drift: a constant change
                out[:, j] = values[-1, j] + self.drift_[j] * np.arange(1, steps + 1)
                continue
            series = list(values[-(self.lags + 1) :, j])
            for h in range(steps):
                x = _inputs(np.asarray(series[-(self.lags + 1) :]), self.lags, self.use_level_[j])
                series.append(series[-1] + float(model.predict(x)[0]))
                out[h, j] = series[-1]
        if not return_interval:
            return out
        z = norm.ppf(0.5 + self.coverage / 2)
        half = z * np.sqrt(np.arange(1, steps + 1))[:, None] * self.rmse_[None, :]
        return out, out - half, out + half
