"""The learned model's per-epoch inputs, computed from what the store keeps.

A rule sees the site's :class:`~gprwarn.core.Reference` and a window of
:class:`~gprwarn.core.Observation` (an epoch's features, uncertainty and
missing blocks); the inputs are built from those alone, so ``ingest`` computes
them for a new epoch exactly as training did, without the survey file.

Inputs (version :data:`INPUT_VERSION`, in :data:`INPUT_NAMES` order):

``drop_z``
    Relative drop of the longest H1 bar (the tunnel's own hole) against the
    reference, in standard deviations of what measurement noise alone gives
    at this epoch's uncertainty (the noise band of :mod:`gprwarn.noise`).
``count_z``
    Change of the number of H1 bars against the reference, in standard
    deviations of the noise band's count.
``drop``
    The relative drop itself (a fraction): how much the hole shrank,
    whatever the noise.
``h1_sum_ratio``
    Sum of all H1 bar lengths over the reference's longest bar.
``h1_count_ratio``
    Number of H1 bars per region block.
``h0_mean_ratio``
    Mean finite H0 bar over the reference's block spacing (blocks drifting
    apart lengthen it).
``drop_z_trend1``, ``drop_z_trend2``
    ``drop_z`` now minus one and two epochs before (0 where the history does
    not reach back).
``count_z_trend1``
    ``count_z`` now minus one epoch before.
``missing_fraction``
    Share of the region's blocks not detected in this epoch: a missing block
    of the ring around the opening changes the hole as much as real
    movement does, and the noise band (positions only) does not cover it.

Version 2 adds the movement channel (:mod:`gprwarn.movement`), both in noise
units and squashed like the z inputs:

``convergence_z``
    The ring's pooled convergence towards the opening over its noise.
``max_move_ratio``
    The largest region block displacement over its noise, divided by what
    noise alone gives the largest of the region's blocks once in 15,000
    epochs (``move_max_z / move_max_z_limit``; 1 is the movement rule's line).

Where the movement channel measured nothing (registration refused, no
position uncertainty, an epoch stored before the channel) these are NaN and
a version-2 model says nothing for the epoch, as for an epoch without a
barcode; the rules still speak.

The two noise-scaled inputs and their trends are squashed by
``sign(z) * log1p(|z|)``: a site surveyed with a tiny uncertainty turns a
small real drop into a huge z, and the kernel must still see it as "far
beyond noise" rather than as an outlier that dominates every distance. Every
input is dimensionless, so the model transfers across block sizes and
opening sizes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from gprwarn.core import Observation, Reference, drop_band, relative_drop

#: The inputs from the topology (version 1 is these alone).
TOPOLOGY_INPUTS: tuple[str, ...] = (
    "drop_z",
    "count_z",
    "drop",
    "h1_sum_ratio",
    "h1_count_ratio",
    "h0_mean_ratio",
    "drop_z_trend1",
    "drop_z_trend2",
    "count_z_trend1",
    "missing_fraction",
)
#: The inputs from the movement channel, added in version 2.
MOVEMENT_INPUTS: tuple[str, ...] = ("convergence_z", "max_move_ratio")

#: Every input version this gprwarn computes: a model file names its own, so a
#: model trained on version 1 keeps working.
INPUT_SETS: dict[int, tuple[str, ...]] = {
    1: TOPOLOGY_INPUTS,
    2: TOPOLOGY_INPUTS + MOVEMENT_INPUTS,
}
#: The version models are trained on unless asked (``gprwarn train --input-version``):
#: the shipped model's. Version 2 trades CRITICAL lead for specificity on the
#: held-out campaign (docs/EVALUATION.md), not a gain on both, so the CRITICAL
#: key stays the topology's.
INPUT_VERSION = 1
INPUT_NAMES: tuple[str, ...] = INPUT_SETS[INPUT_VERSION]

#: Epochs before the evaluated one the trend inputs read.
TREND_EPOCHS = 2

#: Smallest noise standard deviation of the relative drop (a zero-noise survey).
DROP_STD_FLOOR = 1e-4
#: Smallest noise standard deviation of the H1 count, in bars.
COUNT_STD_FLOOR = 0.5


def _squash(z: float) -> float:
    return math.copysign(math.log1p(abs(z)), z)


def _sigma(reference: Reference, obs: Observation) -> float | None:
    return obs.sigma if obs.sigma is not None else reference.sigma


def _noise_z(reference: Reference, obs: Observation) -> tuple[float, float]:
    """(drop_z, count_z) before squashing."""
    drop = relative_drop(reference, obs)
    count = float(obs.features.get("h1_count", math.nan))
    band = reference.band
    drop_std, count_std = DROP_STD_FLOOR, COUNT_STD_FLOOR
    if band is not None:
        sigma = _sigma(reference, obs)
        # The band's width scales linearly with the uncertainty (NoiseBand.drop_bounds).
        ratio = sigma / band.sigma if sigma is not None and band.sigma > 0 else 1.0
        drop_std = max(band.drop_std * ratio, DROP_STD_FLOOR)
        count_std = max(band.count_std, COUNT_STD_FLOOR)
    return drop / drop_std, (count - reference.h1_count) / count_std


def _level_inputs(reference: Reference, obs: Observation) -> list[float]:
    f = obs.features
    drop_z, count_z = _noise_z(reference, obs)
    length_ref = reference.h1_longest_length
    spacing = math.nan
    if reference.long_threshold is not None:
        from gprwarn.topology.features import LONG_THRESHOLD_SPACINGS

        spacing = reference.long_threshold / LONG_THRESHOLD_SPACINGS
    return [
        _squash(drop_z),
        _squash(count_z),
        relative_drop(reference, obs),
        float(f.get("h1_length_sum", math.nan)) / length_ref,
        float(f.get("h1_count", math.nan)) / max(obs.n_region, 1),
        float(f.get("h0_finite_length_mean", math.nan)) / spacing,
    ]


def _movement_inputs(obs: Observation) -> list[float]:
    m = obs.movement
    peak = m.get("move_max_z", math.nan) / m.get("move_max_z_limit", math.nan)
    return [_squash(m.get("move_convergence_z", math.nan)), _squash(peak)]


def epoch_inputs(
    reference: Reference,
    history: Sequence[Observation],
    index: int,
    version: int = INPUT_VERSION,
) -> npt.NDArray[np.float64]:
    """The inputs of ``history[index]`` (shape ``(len(INPUT_SETS[version]),)``).

    ``history`` is the site's epochs in time order, as the rule engine passes
    them; the trends read up to :data:`TREND_EPOCHS` epochs before ``index``.
    Non-finite entries mean the epoch has no usable barcode (no H1 bar or no
    feature at all) or, from version 2, no movement statistics; the rule
    says nothing for it.
    """
    if version not in INPUT_SETS:
        raise ValueError(f"input version must be one of {sorted(INPUT_SETS)}, got {version!r}")
    now = _level_inputs(reference, history[index])
    earlier = [
        _level_inputs(reference, history[index - j]) if index - j >= 0 else now
        for j in range(1, TREND_EPOCHS + 1)
    ]
    trends = [now[0] - earlier[0][0], now[0] - earlier[1][0], now[1] - earlier[0][1]]
    obs = history[index]
    missing = [obs.n_missing / max(obs.n_region, 1)]
    moved = _movement_inputs(obs) if version >= 2 else []
    return np.array(now + trends + missing + moved, dtype=np.float64)


def gate_open(reference: Reference, obs: Observation) -> bool:
    """Whether the learned rule may raise a level on this epoch: its H1 drop left the noise band.

    The gate is closed when the relative drop of the longest H1 bar lies
    inside the site's noise band at this epoch's uncertainty
    (:func:`gprwarn.core.drop_band`, both edges: the hole neither shrank nor
    grew beyond what measurement noise gives). The band is what separates
    noise from movement for the monitoring core, and it is the input the
    classifier cannot learn well from a few hundred quiet epochs: on quiet
    sites the other inputs (H1 count and its trend above all, which missing
    blocks and noise change by several bars) drift far enough to make an
    ungated model alarm on about 3 % of quiet epochs. Closed when the site has
    no band (its surveys give no position uncertainty): the inputs are scaled
    by the band and fall back to floors there, on which the model called every
    epoch of a quiet site without ``position_sigma`` collapse imminent; the
    rules say UNKNOWN for such a site instead. Open when the hole is gone.
    """
    bounds = drop_band(reference, obs)
    if bounds is None:
        return False
    drop = relative_drop(reference, obs)
    return not (bounds[0] <= drop <= bounds[1])


def sequence_gates(reference: Reference, history: Sequence[Observation]) -> npt.NDArray[np.bool_]:
    """:func:`gate_open` of every epoch of a history."""
    return np.array([gate_open(reference, obs) for obs in history], dtype=bool)


def sequence_inputs(
    reference: Reference, history: Sequence[Observation], version: int = INPUT_VERSION
) -> npt.NDArray[np.float64]:
    """The inputs of every epoch of a history, shape ``(epochs, len(INPUT_SETS[version]))``."""
    if not history:
        return np.empty((0, len(INPUT_SETS[version])))
    return np.stack([epoch_inputs(reference, history, i, version) for i in range(len(history))])
