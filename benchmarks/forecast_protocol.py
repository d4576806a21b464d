"""The study's forecasting protocol: train on epochs 0-15, predict epochs 16-20.

Run::

    python benchmarks/forecast_protocol.py                      # samples/blast20.nc if present
    python benchmarks/forecast_protocol.py --survey FILE.nc     # any survey with >= 21 epochs
    python benchmarks/forecast_protocol.py --synthetic          # the built-in synthetic site
    python benchmarks/forecast_protocol.py --campaign DIR       # every sequence of a campaign

A campaign's sequences have 10 blasts (11 epochs), too few for 16 + 5: the
protocol is adapted to train on epochs 0-7 and predict 8-10 (the study's
split is 16 of 21, 76 %; 8 of 11 is 73 %, and 8 epochs are the fewest the
forward score can use with two origins), for the features the study learned
from only, and the errors are averaged over the sequences where a feature is
finite.

The features are those of ``gprwarn features``: the 42 blocks nearest the
opening on the reference epoch, thresholds fixed on that epoch. Three ways to
predict epochs 16-20 are scored:

- 5-step: one forecast from epoch 15;
- rolling one-step, fixed model: the model fitted on 0-15 sees each new epoch
  before predicting the next (``predict(1, context=history[:t])``);
- rolling one-step, refitted on every epoch seen so far.

Baselines, from the same context: last value, and linear extrapolation (the
line through the last two observed epochs). The error of a feature is the mean
over epochs 16-20 of ``|prediction - truth| / |truth|``, in percent. Features
that are NaN in some epoch (a birth of no bar) are reported as n/a.

The synthetic site (``--synthetic``, and the fallback when no sample exists)
is a mosaic of 5 m blocks around a 20.59 m x 17.49 m opening whose blocks
converge into it by the study's Table 5 displacements (crown column above the
opening, maximum column elsewhere, decaying away from the opening), with 3 cm
survey noise: the study's shape, not a simulation.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from gprwarn.forecast import FeatureForecaster
from gprwarn.topology import FEATURE_NAMES

ROOT = Path(__file__).resolve().parents[1]
TRAIN, TEST = 16, 5

#: the study's Table 5 (m): maximum and crown displacement after each blast 0..20
TABLE5_MAX = [0.232, 0.264, 0.282, 0.331, 0.389, 0.788, 0.924, 1.04, 1.149, 1.257, 1.40,
              1.671, 1.997, 2.14, 2.45, 2.688, 3.028, 3.44, 3.81, 4.264, 4.758]  # fmt: skip
TABLE5_CROWN = [0.208, 0.212, 0.249, 0.253, 0.272, 0.488, 0.580, 0.674, 0.804, 0.908, 1.12,
                1.292, 1.389, 1.67, 1.843, 2.08, 2.121, 2.457, 2.65, 2.97, 3.331]  # fmt: skip
#: the study's reported error bounds (percent) for its learned features
STUDY = {2: 10.0, 8: 2.5, 13: 10.0}


def synthetic_survey(seed: int = 0):
    """A 21-epoch survey with the study's shape (see the module docstring)."""
    from gprwarn.survey import Opening, Survey

    rng = np.random.default_rng(seed)
    width, height = 20.59, 17.49
    # two joint sets, 5 m apart, dips 50 and 100 degrees: block centres on a sheared lattice
    a = 5.0 * np.array([np.cos(np.radians(50)), np.sin(np.radians(50))])
    b = 5.0 * np.array([np.cos(np.radians(100)), np.sin(np.radians(100))])
    i, j = np.meshgrid(np.arange(-12, 13), np.arange(-12, 13))
    centres = i.reshape(-1, 1) * a + j.reshape(-1, 1) * b + rng.normal(0, 0.3, (i.size, 2))
    # arched opening: a half-ellipse roof on a rectangle, centred at the origin
    x, y = centres[:, 0], centres[:, 1]
    half_w, wall = width / 2, height - width / 2
    inside = (np.abs(x) < half_w) & (y < wall / 2) & (y > -height / 2)
    inside |= (x / half_w) ** 2 + ((y - wall / 2) / (width / 2)) ** 2 < 1
    keep = ~inside & (np.abs(x) < 40) & (np.abs(y) < 35)
    centres = centres[keep]
    r = np.hypot(centres[:, 0], centres[:, 1])
    inward = -centres / r[:, None]
    decay = np.exp(-np.maximum(r - 0.5 * np.hypot(width, height) / 2, 0) / 8.0)
    crown = np.clip(centres[:, 1] / r, 0, 1)  # 1 straight above the opening, 0 at the walls
    positions = []
    for blast in range(21):
        u = crown * TABLE5_CROWN[blast] + (1 - crown) * TABLE5_MAX[blast]
        moved = centres + inward * (u * decay)[:, None] + rng.normal(0, 0.03, centres.shape)
        positions.append(moved)
    t0 = np.datetime64("2026-01-01T00:00:00", "ns")
    return Survey(
        site_id="synthetic-table5",
        times=t0 + np.arange(21) * np.timedelta64(3600, "s"),
        block_ids=np.arange(len(centres), dtype=np.int64),
        positions=np.array(positions),
        position_sigma=0.03,
        events=np.arange(21, dtype=np.int64),
        opening=Opening(0.0, 0.0, width, height),
    )


def feature_history(survey) -> np.ndarray:
    """Per-epoch Table 1 features, shape (epochs, 14), as ``gprwarn features`` computes them."""
    from gprwarn.site.records import survey_features

    result = survey_features(survey)
    return np.array([[e["features"][name] for name in FEATURE_NAMES] for e in result["epochs"]])


def relative_error(pred: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Mean over epochs of |pred - truth| / |truth|, percent, per feature (inf where truth = 0)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.abs(pred - truth) / np.abs(truth)
    rel[(truth == 0) & (pred == truth)] = 0.0
    return 100 * np.mean(rel, axis=0)


def run(history: np.ndarray, **params) -> dict[str, np.ndarray]:
    """Predictions of epochs 16-20 by every method, each (5, n_features)."""
    train = history[:TRAIN]
    model = FeatureForecaster(**params).fit(train)
    h = np.arange(1, TEST + 1)[:, None]
    out = {
        "lssvm_5": model.predict(TEST),
        "last_5": np.repeat(train[-1:], TEST, axis=0),
        "linear_5": train[-1] + h * (train[-1] - train[-2]),
    }
    roll, refit, last, linear = [], [], [], []
    for t in range(TRAIN, TRAIN + TEST):
        seen = history[:t]
        roll.append(model.predict(1, context=seen)[0])
        refit.append(FeatureForecaster(**params).fit(seen).predict(1)[0])
        last.append(seen[-1])
        linear.append(2 * seen[-1] - seen[-2])
    out |= {"lssvm_roll": np.array(roll), "refit_roll": np.array(refit)}
    out |= {"last_roll": np.array(last), "linear_roll": np.array(linear)}
    return out


def campaign(directory: Path, params: dict) -> int:
    """The adapted protocol (train on 0-7, predict 8-10) over every sequence of a campaign."""
    from gprwarn.survey import read_survey

    train, test = 8, 3
    studied = [f - 1 for f in (2, 8, 13, 14)]
    rows: dict[str, list[list[float]]] = {k: [] for k in ("model", "last", "roll", "lastroll")}
    worse = np.zeros(len(studied), dtype=int)
    counted = np.zeros(len(studied), dtype=int)
    paths = sorted(directory.glob("*.nc"))
    for path in paths:
        history = feature_history(read_survey(path))[: train + test][:, studied]
        if len(history) < train + test:
            continue
        finite = np.all(np.isfinite(history), axis=0)
        cols = np.flatnonzero(finite)
        model = FeatureForecaster(**params).fit(history[:train, cols])
        truth = history[train:, cols]
        got = {
            "model": model.predict(test),
            "last": np.repeat(history[train - 1 : train, cols], test, axis=0),
            "roll": np.array(
                [model.predict(1, context=history[:t, cols])[0] for t in range(train, 11)]
            ),
            "lastroll": history[train - 1 : train + test - 1, cols],
        }
        for key, pred in got.items():
            row = np.full(len(studied), np.nan)
            row[cols] = relative_error(pred, truth)
            rows[key].append(list(row))
        worse[cols] += np.array(rows["model"][-1])[cols] > np.array(rows["last"][-1])[cols] + 1e-9
        counted[cols] += 1
    table = {k: np.array(v) for k, v in rows.items()}
    print(f"source: {directory} ({len(table['model'])} sequences); train epochs 0-7, predict 8-10")
    print("FeatureForecaster(" + ", ".join(f"{k}={v!r}" for k, v in params.items()) + ")")
    print("mean relative error over the 3 predicted epochs and the sequences, percent")
    print(f"{'feature':>8} {'3-step':>8} {'last':>8} {'roll':>8} {'last':>8}  worse than last")
    for k, j in enumerate(studied):
        cells = []
        for key in ("model", "last", "roll", "lastroll"):
            col = table[key][:, k]
            col = col[np.isfinite(col)]
            cells.append(f"{col.mean():8.2f}" if col.size else f"{'n/a':>8}")
        print(f"{j + 1:>8} " + " ".join(cells) + f"  {worse[k]} of {counted[k]}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--survey", type=Path, default=None)
    parser.add_argument("--synthetic", action="store_true")
    parser.add_argument("--campaign", type=Path, default=None, help="a campaign directory")
    parser.add_argument("--seed", type=int, default=0, help="seed of the synthetic site")
    parser.add_argument(
        "--score", choices=("forward", "loo"), default="forward", help="FeatureForecaster score"
    )
    parser.add_argument(
        "--selection",
        choices=("paired", "one_se", "min"),
        default="paired",
        help="FeatureForecaster rule",
    )
    parser.add_argument(
        "--no-naive", action="store_true", help="LS-SVM candidates only (no persistence/drift)"
    )
    args = parser.parse_args(argv)
    params = {"score": args.score, "selection": args.selection, "naive": not args.no_naive}
    if args.campaign is not None:
        return campaign(args.campaign, params)

    sample = ROOT / "samples" / "blast20.nc"
    if args.synthetic or (args.survey is None and not sample.exists()):
        source = f"synthetic Table-5 site (seed {args.seed}); NOT a synth simulation"
        survey = synthetic_survey(args.seed)
    else:
        from gprwarn.survey import read_survey

        path = args.survey or sample
        source = str(path)
        survey = read_survey(path)
    history = feature_history(survey)
    if len(history) < TRAIN + TEST:
        print(
            f"{source}: {len(history)} epochs, the protocol needs {TRAIN + TEST}", file=sys.stderr
        )
        return 1
    history = history[: TRAIN + TEST]
    finite = np.all(np.isfinite(history), axis=0)
    truth = history[TRAIN:]
    preds = run(history[:, finite], **params)
    errors = {k: np.full(history.shape[1], np.nan) for k in preds}
    for k, p in preds.items():
        errors[k][finite] = relative_error(p, truth[:, finite])

    print(f"source: {source}; train epochs 0-{TRAIN - 1}, predict {TRAIN}-{TRAIN + TEST - 1}")
    print("FeatureForecaster(" + ", ".join(f"{k}={v!r}" for k, v in params.items()) + ")")
    print("mean relative error over the 5 predicted epochs, percent (study bound in brackets)")
    cols = [
        "lssvm_5",
        "last_5",
        "linear_5",
        "lssvm_roll",
        "refit_roll",
        "last_roll",
        "linear_roll",
    ]
    heads = ["5-step", "last", "linear", "roll", "roll-refit", "last", "linear"]
    print(f"{'#':>2} {'feature':<27} {'truth 16..20':>17} |" + "".join(f"{h:>11}" for h in heads))
    groups = f"{'--- 5-step from epoch 15 ---':>33}{'--- rolling one-step ---':>44}"
    print(f"{'':>2} {'':<27} {'':>17} |{groups}")
    for j, name in enumerate(FEATURE_NAMES):
        span = f"{truth[0, j]:.4g}..{truth[-1, j]:.4g}"
        label = f"{name}" + (f" [<{STUDY[j + 1]:g}]" if j + 1 in STUDY else "")
        cells = "".join(
            f"{'n/a':>11}" if not finite[j] else f"{errors[c][j]:>11.3f}" for c in cols
        )
        print(f"{j + 1:>2} {label:<27} {span:>17} |{cells}")
    verdicts = []
    for feature, bound in STUDY.items():
        j = feature - 1
        if not finite[j]:
            verdicts.append(f"feature {feature}: n/a")
            continue
        five, roll = errors["lssvm_5"][j], errors["lssvm_roll"][j]
        verdicts.append(
            f"feature {feature}: 5-step {five:.2f}% {'<' if five < bound else '>='} {bound:g}%, "
            f"rolling {roll:.2f}% {'<' if roll < bound else '>='} {bound:g}%"
        )
    print("study bounds: " + "; ".join(verdicts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
