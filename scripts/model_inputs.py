"""Which inputs add skill to the learned model: grouped cross-validation on the TRAINING campaign.

    python scripts/model_inputs.py --jobs 2

For the model's inputs (``gprwarn.learn.inputs``, version 1) and the same
plus candidate inputs from the movement channel and the diagram distances,
the grouped 8-fold error of the LS-SVM classifier over the model's grid
(whole sequences held out, ``gprwarn.lssvm.cv.grouped_cv_errors``) and the
point it picks. Only the training campaign is read: what is chosen here is
then judged on the held-out campaign by ``scripts/evaluate.py``.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from gprwarn.formatting import markdown_table
from gprwarn.learn import labels
from gprwarn.learn.dataset import SiteSequence, load_sequences
from gprwarn.learn.model import GAMMAS, OPERATING_FOLDS, SIGMA_FACTORS
from gprwarn.lssvm.cv import grouped_cv_errors

ROOT = Path(__file__).resolve().parent.parent


def _squash(z: float) -> float:
    return math.copysign(math.log1p(abs(z)), z)


def movement_inputs(seq: SiteSequence) -> np.ndarray:
    """The ring's convergence and the largest block displacement, in noise units, squashed."""
    rows = []
    for obs in seq.observations:
        m = obs.movement
        conv = m.get("move_convergence_z", math.nan)
        peak = m.get("move_max_z", math.nan) / m.get("move_max_z_limit", math.nan)
        rows.append([_squash(conv), _squash(peak)])
    return np.asarray(rows, dtype=np.float64)


def distance_inputs(seq: SiteSequence) -> np.ndarray:
    """Diagram distances to the reference over the reference's longest H1 bar."""
    length = seq.reference.h1_longest_length
    names = ("h1_bottleneck_reference", "h1_wasserstein_reference", "h0_wasserstein_reference")
    return np.asarray(
        [[obs.features.get(n, math.nan) / length for n in names] for obs in seq.observations],
        dtype=np.float64,
    )


def rows(sequences: list[SiteSequence], extras: tuple[str, ...]) -> tuple[np.ndarray, ...]:
    xs, ys, gs = [], [], []
    for g, seq in enumerate(sequences):
        parts = [seq.inputs(1)]  # version 1: the topology alone
        if "movement" in extras:
            parts.append(movement_inputs(seq))
        if "distances" in extras:
            parts.append(distance_inputs(seq))
        X = np.hstack(parts)
        y = labels.states_from_truth(
            seq.truth,
            opening_height=seq.opening_height,
            reference=seq.reference_index,
            source=seq.source,
        )
        # Every candidate set is scored on the same epochs: those where all of them exist.
        full = np.hstack([seq.inputs(1), movement_inputs(seq), distance_inputs(seq)])
        keep = np.all(np.isfinite(full), axis=1)
        xs.append(X[keep])
        ys.append(y[keep])
        gs.append(np.full(int(keep.sum()), g))
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(gs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--campaign", type=Path, default=ROOT / "build" / "campaigns" / "train")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    files = sorted(str(p) for p in args.campaign.glob("*.nc"))
    start = time.perf_counter()
    sequences = load_sequences(files, jobs=args.jobs)
    print(f"{len(sequences)} training sequences ingested in {time.perf_counter() - start:.0f} s")
    table = []
    for extras in ((), ("movement",), ("distances",), ("movement", "distances")):
        X, y, groups = rows(sequences, extras)
        sigmas = [f * math.sqrt(X.shape[1]) for f in SIGMA_FACTORS]
        start = time.perf_counter()
        errors = grouped_cv_errors(
            X, y, groups, gammas=GAMMAS, sigmas=sigmas, n_splits=OPERATING_FOLDS
        )
        w, g = np.unravel_index(np.argmin(errors), errors.shape)
        table.append(
            [
                "inputs v1" + "".join(f" + {e}" for e in extras),
                X.shape[1],
                len(y),
                f"{errors[w, g]:.3f}",
                f"{GAMMAS[g]:.3g}",
                f"{sigmas[w]:.3g}",
                f"{time.perf_counter() - start:.0f} s",
            ]
        )
        print(table[-1], flush=True)
    print()
    print(
        markdown_table(
            ["inputs", "columns", "epochs", "grouped error", "gamma", "sigma", "time"], table
        )
    )


if __name__ == "__main__":
    main()
