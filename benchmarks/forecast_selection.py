"""How the forecaster should choose among its candidates: a development set, not the samples.

Run::

    python benchmarks/forecast_selection.py [--cache build/forecast_dev] [--jobs 2]

The study's protocol (train on epochs 0-15, predict 16-20, 5-step and rolling
one-step from the fixed model) on sequences that are *not* the ones
``forecast_protocol.py`` reports, so that the forecaster's default can be
chosen here and reported there:

- twelve ``synth --preset coarse --blasts 20`` runs, three seeds at each of
  four calibrations (0.007 ... 0.010), simulated once into ``--cache``
  (about 27 s each);
- four seeds (1-4) of the synthetic Table-5 site (the reported one is seed 0).

For every choice of ``score`` x ``selection`` and for the last value, the
table gives the mean relative error (percent) over the 5 predicted epochs and
every finite feature (those whose truth is 0 somewhere, 11 and 12 after a
collapse, are left out: any error is infinite there), over the features 2
and 8 alone, and the mean of the per-feature ratios to the last value's
error (where that is not 0).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

# the script's folder is on sys.path when it is run: the protocol's helpers are shared
import forecast_protocol as protocol
import numpy as np

from gprwarn.forecast import FeatureForecaster

ROOT = Path(__file__).resolve().parents[1]
RUNS = [(cal, seed) for cal in ("0.008", "0.009") for seed in (11, 12, 13)] + [
    (cal, seed) for cal in ("0.007", "0.010") for seed in (21, 22, 23)
]
#: (score, selection, window); window 99 takes every origin
RULES = [
    ("loo", "min", 5),
    ("loo", "one_se", 5),
    ("forward", "min", 99),
    ("forward", "one_se", 99),
    ("forward", "min", 5),
    ("forward", "one_se", 5),
    ("forward", "one_se", 8),
]


def simulated(cache: Path, jobs: int) -> list[Path]:
    """The twelve coarse runs, simulating those not yet in ``cache``."""
    cache.mkdir(parents=True, exist_ok=True)
    paths = [cache / f"coarse20_cal{cal}_seed{seed}.nc" for cal, seed in RUNS]

    def make(run: tuple[str, int], path: Path) -> None:
        if path.exists():
            return
        cal, seed = run
        command = [sys.executable, "-m", "synth", "blast", "--preset", "coarse", "--blasts"]
        command += ["20", "--seed", str(seed), "--calibration", cal, "--out", str(path)]
        subprocess.run(command, check=True, capture_output=True)

    with ThreadPoolExecutor(max_workers=jobs) as pool:
        list(pool.map(make, RUNS, paths))
    return paths


def errors(history: np.ndarray, score: str | None, selection: str | None, window: int) -> tuple:
    """5-step and rolling relative errors per finite feature; ``score`` None: the last value."""
    cols = np.flatnonzero(np.all(np.isfinite(history[:21]), axis=0))
    train, truth = history[:16, cols], history[16:21, cols]
    if score is None:
        five = np.repeat(train[-1:], 5, axis=0)
        roll = history[15:20, cols]
    else:
        model = FeatureForecaster(score=score, selection=selection, window=window).fit(train)
        five = model.predict(5)
        roll = np.array([model.predict(1, context=history[:t, cols])[0] for t in range(16, 21)])
    return cols, protocol.relative_error(five, truth), protocol.relative_error(roll, truth)


def summary(name: str, results: list[tuple], baseline: list[tuple]) -> str:
    cells = [f"{name:<26}"]
    for k in (1, 2):  # 5-step, rolling
        err = [r[k] for r in results]
        base = [b[k] for b in baseline]
        flat = np.concatenate([e[np.isfinite(e)] for e in err])
        by = {
            f: [e[list(r[0]).index(f - 1)] for e, r in zip(err, results, strict=True)]
            for f in (2, 8)
        }
        # a truth of 0 makes any relative error infinite: such entries are left out
        keep = [np.isfinite(e) & np.isfinite(b) & (b > 0) for e, b in zip(err, base, strict=True)]
        ratios = np.concatenate([e[m] / b[m] for e, b, m in zip(err, base, keep, strict=True)])
        cells.append(
            f"{flat.mean():7.2f} {np.mean(by[2]):7.2f} {np.mean(by[8]):7.2f} {ratios.mean():7.2f}"
        )
    return "  |".join(cells)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cache", type=Path, default=ROOT / "build" / "forecast_dev")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args(argv)
    from gprwarn.survey import read_survey

    groups = {
        "12 coarse runs": [
            protocol.feature_history(read_survey(p)) for p in simulated(args.cache, args.jobs)
        ],
        "synthetic seeds 1-4": [
            protocol.feature_history(protocol.synthetic_survey(seed)) for seed in (1, 2, 3, 4)
        ],
    }
    head = f"{'':<26}   {'all':>7} {'f2':>7} {'f8':>7} {'/last':>7}"
    print("mean relative error over epochs 16-20, percent; /last: mean per-feature ratio")
    print(f"{'':<26}  {'--- 5-step from epoch 15 ---':^31}  |{'--- rolling one-step ---':^32}")
    for group, histories in groups.items():
        print(f"\n{group}\n{head}  |{head[26:]}")
        baseline = [errors(h, None, None, 0) for h in histories]
        print(summary("last value", baseline, baseline))
        for score, selection, window in RULES:
            results = [errors(h, score, selection, window) for h in histories]
            name = f"{score}, {selection}" + (f", last {window}" if score == "forward" else "")
            print(summary(name, results, baseline))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
