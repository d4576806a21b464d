"""Fit + predict time of the feature forecaster per feature on a 20-epoch history.

Run::

    python benchmarks/bench_forecast.py [--repeats 5] [--survey samples/blast20.nc]

The forecaster runs at ingest on every epoch (the product's target: under
20 ms added per epoch on a 20-epoch history for all the features the
warning uses, or after the store's transaction). For each feature the study
learned from (2, 8, 13, 14) the first 20 epochs of the survey are fitted
alone and forecast 5 epochs ahead with intervals; the table gives the median
over ``--repeats`` of ``fit(history).predict(5, return_interval=True)``, for
the default before this version (``selection="one_se", window=5``, no damped
trend) and the current default, interleaved in one run so that both see the
same machine load, and their ratio.

``--long`` times instead what a site's forecast costs as its history grows
(``gprwarn.site.forecast``: the LS-SVM of the four features the warning uses,
``LAGS`` and ``COVERAGE`` as ingest runs it, on random-walk features): fitted
on the whole history, the reference, against the last ``LSSVM_HISTORY``
epochs that ingest fits on, side by side in one run. Up to that length the two
are the same fit.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from gprwarn.forecast import FeatureForecaster

ROOT = Path(__file__).resolve().parents[1]
STUDIED = (2, 8, 13, 14)
CONFIGS = {
    "before": {"selection": "one_se", "window": 5, "damped": False},
    "now": {},
}


def history(path: Path) -> np.ndarray:
    """The first 20 epochs of the survey's Table 1 features, shape (20, 14)."""
    import forecast_protocol as protocol

    from gprwarn.survey import read_survey

    return protocol.feature_history(read_survey(path))[:20]


def timed(params: dict, column: np.ndarray) -> float:
    start = time.perf_counter()
    FeatureForecaster(**params).fit(column).predict(5, return_interval=True)
    return time.perf_counter() - start


def long_histories(lengths: tuple[int, ...] = (21, 64, 100, 200, 400)) -> None:
    """The site forecast's LS-SVM fit by history length: whole history against the last
    ``LSSVM_HISTORY`` epochs (one fit each: the long ones take seconds)."""
    from gprwarn.site.forecast import COVERAGE, LAGS, LSSVM_HISTORY

    def fit_s(matrix: np.ndarray) -> float:
        start = time.perf_counter()
        FeatureForecaster(lags=LAGS, coverage=COVERAGE).fit(matrix).predict(5)
        return time.perf_counter() - start

    rng = np.random.default_rng(0)
    fit_s(np.cumsum(rng.normal(size=(21, 4)), axis=0))  # imports and first calls
    print(f"site forecast, 4 features, LAGS {LAGS}; load average {os.getloadavg()[0]:.2f}")
    print(
        f"{'epochs':>7} {'whole (ms)':>11} {f'last {LSSVM_HISTORY} (ms)':>13} {'whole/last':>11}"
    )
    for n in lengths:
        matrix = np.cumsum(rng.normal(size=(n, 4)), axis=0)
        whole, last = fit_s(matrix), fit_s(matrix[-LSSVM_HISTORY:])
        print(f"{n:>7} {1e3 * whole:>11.0f} {1e3 * last:>13.0f} {whole / last:>11.2f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--survey", type=Path, default=ROOT / "samples" / "blast20.nc")
    parser.add_argument("--long", action="store_true", help="the site forecast by history length")
    args = parser.parse_args(argv)
    if args.long:
        long_histories()
        return 0
    values = history(args.survey)
    timed({}, values[:, :1])  # imports and first calls outside the table
    times: dict[str, dict[int, list[float]]] = {c: {f: [] for f in STUDIED} for c in CONFIGS}
    for _ in range(args.repeats):
        for feature in STUDIED:
            column = values[:, feature - 1 : feature]
            for name, params in CONFIGS.items():
                times[name][feature].append(timed(params, column))
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"{args.survey}: first 20 epochs; median of {args.repeats}; load average {load}")
    print("fit(history).predict(5, return_interval=True) per feature, ms")
    print(f"{'feature':>8} {'before':>9} {'now':>9} {'now/before':>11}  chosen now")
    total = {c: 0.0 for c in CONFIGS}
    for feature in STUDIED:
        med = {c: 1000 * float(np.median(times[c][feature])) for c in CONFIGS}
        for c in CONFIGS:
            total[c] += med[c]
        chosen = FeatureForecaster().fit(values[:, feature - 1 : feature]).chosen_[0]
        ratio = med["now"] / med["before"]
        print(f"{feature:>8} {med['before']:>9.1f} {med['now']:>9.1f} {ratio:>11.2f}  {chosen}")
    ratio = total["now"] / total["before"]
    print(f"{'sum':>8} {total['before']:>9.1f} {total['now']:>9.1f} {ratio:>11.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
