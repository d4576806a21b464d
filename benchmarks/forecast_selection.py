"""How the forecaster should choose among its candidates: a development set, not the samples.

Run::

    python benchmarks/forecast_selection.py [--cache build/forecast_dev] [--jobs 2]
        [--runs 12] [--campaign build/campaigns/train] [--campaign-limit 30]

The study's protocol (train on epochs 0-15, predict 16-20, 5-step and rolling
one-step from the fixed model) on sequences that are *not* the ones
``forecast_protocol.py`` reports, so that the forecaster's default can be
chosen here and reported there:

- twelve ``synth --preset coarse --blasts 20`` runs, three seeds at each of
  four calibrations (0.007 ... 0.010), simulated once into ``--cache``
  (about 27 s each);
- four seeds (1-4) of the synthetic Table-5 site (the reported one is seed 0);
- the first ``--campaign-limit`` sequences of the *training* campaign
  (``--campaign``; 10 blasts, 11 epochs each, so the protocol is adapted:
  train on epochs 0-7, predict 8-10), if it exists. ``--runs`` takes the
  first N coarse runs only (the rest are not simulated); ``--quick`` scores
  only the previous default (forward, one_se, 5) and the current one
  (forward, paired, 5, damped).

For every choice of ``score`` x ``selection`` x ``window`` x damped trend and
for the last value, the table gives the mean relative error (percent) over
the predicted epochs and every finite feature (those whose truth is 0
somewhere, 11 and 12 after a collapse, are left out: any error is infinite
there), over the features the study learned from (2, 8, 13, 14) alone, and
the mean of the per-feature ratios to the last value's error (where that is
not 0).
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
#: (score, selection, window, damped trend); window 99 takes every origin
RULES = [
    ("loo", "min", 5, False),
    ("forward", "one_se", 5, False),
    ("forward", "one_se", 5, True),
    ("forward", "paired", 5, False),
    ("forward", "paired", 5, True),
    ("forward", "paired", 8, True),
]
STUDIED = (2, 8, 13, 14)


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


def errors(history: np.ndarray, rule: tuple | None) -> tuple:
    """Multi-step and rolling relative errors per finite feature; ``rule`` None: the last value.

    21 epochs or more: train on 0-15, predict 16-20; fewer (a campaign's 11):
    train on 0-7, predict 8-10.
    """
    first, ahead = (16, 5) if len(history) >= 21 else (8, 3)
    end = first + ahead
    cols = np.flatnonzero(np.all(np.isfinite(history[:end]), axis=0))
    train, truth = history[:first, cols], history[first:end, cols]
    if rule is None:
        five = np.repeat(train[-1:], ahead, axis=0)
        roll = history[first - 1 : end - 1, cols]
    else:
        score, selection, window, damped = rule
        params = {"score": score, "selection": selection, "window": window, "damped": damped}
        model = FeatureForecaster(**params).fit(train)
        five = model.predict(ahead)
        roll = np.array(
            [model.predict(1, context=history[:t, cols])[0] for t in range(first, end)]
        )
    return cols, protocol.relative_error(five, truth), protocol.relative_error(roll, truth)


def summary(name: str, results: list[tuple], baseline: list[tuple]) -> str:
    cells = [f"{name:<30}"]
    for k in (1, 2):  # 5-step, rolling
        err = [r[k] for r in results]
        base = [b[k] for b in baseline]
        flat = np.concatenate([e[np.isfinite(e)] for e in err])
        by = {
            f: [
                e[list(r[0]).index(f - 1)]
                for e, r in zip(err, results, strict=True)
                if f - 1 in r[0]
            ]
            for f in STUDIED
        }
        # a truth of 0 makes any relative error infinite: such entries are left out
        keep = [np.isfinite(e) & np.isfinite(b) & (b > 0) for e, b in zip(err, base, strict=True)]
        ratios = np.concatenate([e[m] / b[m] for e, b, m in zip(err, base, keep, strict=True)])
        studied = " ".join(f"{np.mean(by[f]):6.2f}" for f in STUDIED)
        cells.append(f"{flat.mean():6.2f} {studied} {ratios.mean():6.2f}")
    return "  |".join(cells)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cache", type=Path, default=ROOT / "build" / "forecast_dev")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--runs", type=int, default=len(RUNS), help="first N coarse runs")
    parser.add_argument("--campaign", type=Path, default=ROOT / "build" / "campaigns" / "train")
    parser.add_argument("--campaign-limit", type=int, default=30)
    parser.add_argument(
        "--quick", action="store_true", help="only the previous and the current default"
    )
    args = parser.parse_args(argv)
    rules = [RULES[1], RULES[4]] if args.quick else RULES
    from gprwarn.survey import read_survey

    del RUNS[args.runs :]
    groups = {
        f"{len(RUNS)} coarse runs (train 0-15, predict 16-20)": [
            protocol.feature_history(read_survey(p)) for p in simulated(args.cache, args.jobs)
        ],
        "synthetic seeds 1-4 (train 0-15, predict 16-20)": [
            protocol.feature_history(protocol.synthetic_survey(seed)) for seed in (1, 2, 3, 4)
        ],
    }
    sequences = sorted(args.campaign.glob("seq*.nc"))[: args.campaign_limit]
    if sequences:
        groups[f"training campaign, {len(sequences)} sequences (train 0-7, predict 8-10)"] = [
            protocol.feature_history(read_survey(p)) for p in sequences
        ]
    studied = " ".join(f"{f'f{f}':>6}" for f in STUDIED)
    head = f"{'':<30}   {'all':>6} {studied} {'/last':>6}"
    print("mean relative error over the predicted epochs, percent; /last: mean per-feature ratio")
    print(f"{'':<30}  {'--- multi-step ---':^41}  |{'--- rolling one-step ---':^41}")
    for group, histories in groups.items():
        print(f"\n{group}\n{head}  |{head[30:]}")
        baseline = [errors(h, None) for h in histories]
        print(summary("last value", baseline, baseline))
        for rule in rules:
            results = [errors(h, rule) for h in histories]
            score, selection, window, damped = rule
            name = f"{score}, {selection}" + (f", {window}" if score == "forward" else "")
            print(summary(name + (", damped" if damped else ""), results, baseline))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
