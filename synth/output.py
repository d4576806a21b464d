"""From simulated epochs to a survey file: GPR noise, undetected blocks, ground truth."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from gprwarn.survey import Opening, Survey, write_survey
from synth.scene import Scene
from synth.stages import Epoch

#: Epoch 0 is surveyed at this instant; epoch k k days later.
START_TIME = np.datetime64("2026-01-01T00:00:00", "ns")
EPOCH_SPACING = np.timedelta64(1, "D")


def opening_of(scene: Scene) -> Opening:
    """The opening's centre and size, as the survey attributes give it."""
    return Opening(
        scene.opening_center_x, scene.opening_center_y, scene.opening_width, scene.opening_height
    )


def measured_positions(
    centroids: npt.NDArray[np.float64],
    rng: np.random.Generator,
    noise: float,
    missing_fraction: float = 0.0,
) -> npt.NDArray[np.float64]:
    """True centroids (epochs, blocks, 2) plus Gaussian noise, some blocks undetected (NaN).

    At least one block per epoch is always detected (an all-NaN epoch breaks
    the survey contract).
    """
    if noise < 0:
        raise ValueError(f"noise must be >= 0 m, got {noise}")
    if not 0.0 <= missing_fraction < 1.0:
        raise ValueError(f"missing fraction must be in [0, 1), got {missing_fraction}")
    out = centroids + rng.normal(0.0, noise, size=centroids.shape) if noise else centroids.copy()
    if missing_fraction:
        n_epochs, n_blocks = centroids.shape[:2]
        k = min(round(missing_fraction * n_blocks), n_blocks - 1)
        for e in range(n_epochs):
            out[e, rng.choice(n_blocks, size=k, replace=False)] = np.nan
    return out


def epochs_to_survey(
    scene: Scene,
    epochs: Sequence[Epoch],
    block_ids: npt.NDArray[np.int64],
    *,
    site_id: str,
    noise: float = 0.02,
    missing_fraction: float = 0.0,
    seed: int = 0,
    attrs: dict[str, object] | None = None,
) -> Survey:
    """One survey epoch per simulated epoch, with noise and the ground truth."""
    # A separate stream from the simulation's, so noise settings never change the rock.
    rng = np.random.default_rng([seed, 1])
    truth_positions = np.stack([e.centroids for e in epochs])
    positions = measured_positions(truth_positions, rng, noise, missing_fraction)
    n = len(epochs)
    return Survey(
        site_id=site_id,
        # numpy's stubs type timedelta64 * int array as an int array; it is timedelta64[D]
        # here, and the sum datetime64[ns].
        times=START_TIME + EPOCH_SPACING * np.arange(n),  # type: ignore[arg-type]
        block_ids=np.asarray(block_ids, dtype=np.int64),
        positions=positions,
        position_sigma=float(noise),
        events=np.array([e.event for e in epochs], dtype=np.int64),
        opening=opening_of(scene),
        truth={
            "truth_crown_displacement": np.array([e.crown_displacement for e in epochs]),
            "truth_max_displacement": np.array([e.max_displacement for e in epochs]),
            "truth_broken_fraction": np.array([e.broken_fraction for e in epochs]),
        },
        attrs=dict(attrs or {}),
    )


def write(survey: Survey, path: str | Path) -> Path:
    """Write through the foundation's survey writer (atomic)."""
    return write_survey(survey, path)
