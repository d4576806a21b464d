"""THE definition of an epoch's damage state, from the simulator's ground truth.

Only synthetic survey files carry the truth (``truth_crown_displacement``,
``truth_broken_fraction``, ``truth_max_displacement``, one value per epoch);
everything that trains or scores the learned warning takes its labels from
here, and nowhere else.

Definition (every quantity is measured from the reference epoch, event 0, so
what the excavation alone did is not counted):

``dc_k = c_k - c_0``
    crown displacement since the reference (m), ``c`` = ``truth_crown_displacement``;
``db_k = b_k - b_0``
    broken-bond fraction since the reference, ``b`` = ``truth_broken_fraction``;
``g_k = c_k - c_{k-1}``
    the crown's growth over the last epoch (m), 0 at the first epoch.

``H`` is the opening height (``tunnel_height``; the study's 17.49 m when the
file does not say).

- **collapse** at epoch ``k`` when ``dc_k >= COLLAPSE_CROWN * H`` (3 % of the
  opening height, 0.52 m for the study's opening: the size of the study's
  jump at blast 5, 0.272 -> 0.488 m, plus its next epoch). The *collapse
  epoch* of a sequence, from which lead times are counted, is the first such
  epoch (:func:`collapse_epoch`).
- **collapse imminent** (state 2) when the epoch is collapsed, or the crown is
  moving fast: ``g_k >= IMMINENT_GROWTH * H`` (0.5 % of the height, 8.7 cm, in
  one epoch) while ``dc_k >= DAMAGE_CROWN * H``. The state is causal: it reads
  the truth up to epoch ``k`` only.
- **damaged** (state 1) when not imminent and ``dc_k >= DAMAGE_CROWN * H``
  (0.2 %, 3.5 cm) or ``db_k >= DAMAGE_BROKEN`` (2 % of the bonds broke since
  the reference).
- **stable** (state 0) otherwise. A quiet site (no blast) is stable throughout.

A user-labelled survey file may carry ``truth_state(time)`` (0, 1, 2) instead;
it is then taken as given.

``truth_max_displacement`` is the largest displacement of any block (wall and
floor included); the states do not use it because the crown is where the study
locates the collapse zone, but :func:`truth_table` returns it for reports.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from gprwarn.exceptions import LabelError

# Defined with the model that predicts it, labelled here.
from gprwarn.learn.predict import State as State

#: Collapse: crown displacement since the reference, as a fraction of the opening height.
COLLAPSE_CROWN = 0.03
#: Damage: crown displacement since the reference, as a fraction of the opening height.
DAMAGE_CROWN = 0.002
#: Damage: broken-bond fraction since the reference.
DAMAGE_BROKEN = 0.02
#: Imminent: crown growth over one epoch, as a fraction of the opening height.
IMMINENT_GROWTH = 0.005
#: The study's opening height (m), when a file does not give its own.
STUDY_OPENING_HEIGHT = 17.49

TRUTH_CROWN = "truth_crown_displacement"
TRUTH_BROKEN = "truth_broken_fraction"
TRUTH_MAX = "truth_max_displacement"
TRUTH_STATE = "truth_state"


def _series(truth: Mapping[str, Any], name: str, n: int | None, source: str) -> npt.NDArray:
    if name not in truth:
        raise LabelError(f"{source}: {name}: missing; damage states need the simulator's truth")
    values = np.asarray(truth[name], dtype=np.float64)
    if values.ndim != 1 or (n is not None and len(values) != n):
        raise LabelError(f"{source}: {name}: must have one value per epoch")
    if not np.all(np.isfinite(values)):
        raise LabelError(f"{source}: {name}: must be finite")
    return values


def damage_states(
    crown: npt.ArrayLike,
    broken: npt.ArrayLike,
    *,
    opening_height: float = STUDY_OPENING_HEIGHT,
    reference: int = 0,
) -> npt.NDArray[np.int64]:
    """The damage state of every epoch of one sequence, in time order.

    Parameters
    ----------
    crown : array_like, shape (epochs,)
        ``truth_crown_displacement`` (m).
    broken : array_like, shape (epochs,)
        ``truth_broken_fraction``.
    opening_height
        The opening's height (m), the scale of the displacement thresholds.
    reference
        Index of the reference epoch (event 0).

    Returns
    -------
    ndarray of int64, shape (epochs,)
        :class:`State` values.
    """
    c = np.asarray(crown, dtype=np.float64)
    b = np.asarray(broken, dtype=np.float64)
    if c.shape != b.shape or c.ndim != 1:
        raise ValueError(f"crown and broken must be 1-D of one length, got {c.shape}, {b.shape}")
    if not opening_height > 0:
        raise ValueError(f"opening_height must be > 0, got {opening_height}")
    dc = c - c[reference]
    db = b - b[reference]
    growth = np.diff(c, prepend=c[:1])
    damaged = (dc >= DAMAGE_CROWN * opening_height) | (db >= DAMAGE_BROKEN)
    collapsed = dc >= COLLAPSE_CROWN * opening_height
    fast = (growth >= IMMINENT_GROWTH * opening_height) & (dc >= DAMAGE_CROWN * opening_height)
    states = np.full(c.shape, State.STABLE, dtype=np.int64)
    states[damaged] = State.DAMAGED
    states[collapsed | fast] = State.COLLAPSE_IMMINENT
    return states


def collapse_epoch(
    crown: npt.ArrayLike, *, opening_height: float = STUDY_OPENING_HEIGHT, reference: int = 0
) -> int | None:
    """Index of the first epoch whose crown displacement passes the collapse definition.

    Only epochs from the reference on count. None when the sequence never collapses.
    """
    c = np.asarray(crown, dtype=np.float64)
    hit = np.nonzero(c[reference:] - c[reference] >= COLLAPSE_CROWN * opening_height)[0]
    return int(reference + hit[0]) if hit.size else None


def states_from_truth(
    truth: Mapping[str, Any],
    *,
    opening_height: float | None = None,
    reference: int = 0,
    source: str = "survey",
) -> npt.NDArray[np.int64]:
    """The damage states of one site's epochs (time order) from its truth series.

    A ``truth_state`` series (user-labelled files: 0 stable, 1 damaged, 2
    collapse imminent) is taken as given; otherwise the states are derived
    from ``truth_crown_displacement`` and ``truth_broken_fraction`` by
    :func:`damage_states`.

    Raises
    ------
    LabelError
        When neither ``truth_state`` nor the two displacement series are
        present and valid (the message names the source and the variable).
    """
    if TRUTH_STATE in truth:
        values = _series(truth, TRUTH_STATE, None, source)
        if not np.all(np.isin(values, [s.value for s in State])):
            raise LabelError(
                f"{source}: {TRUTH_STATE}: must be 0 (stable), 1 (damaged) or 2 "
                "(collapse imminent)"
            )
        return values.astype(np.int64)
    crown = _series(truth, TRUTH_CROWN, None, source)
    broken = _series(truth, TRUTH_BROKEN, len(crown), source)
    height = STUDY_OPENING_HEIGHT if opening_height is None else opening_height
    return damage_states(crown, broken, opening_height=height, reference=reference)


def collapse_from_truth(
    truth: Mapping[str, Any],
    *,
    opening_height: float | None = None,
    reference: int = 0,
    source: str = "survey",
) -> int | None:
    """The collapse epoch (position in time order) from the truth series, or None.

    From ``truth_crown_displacement`` when present; a user-labelled file with
    only ``truth_state`` collapses at its first collapse-imminent epoch.
    """
    if TRUTH_CROWN not in truth and TRUTH_STATE in truth:
        states = states_from_truth(truth, source=source)
        hit = np.nonzero(states == State.COLLAPSE_IMMINENT)[0]
        return int(hit[0]) if hit.size else None
    crown = _series(truth, TRUTH_CROWN, None, source)
    height = STUDY_OPENING_HEIGHT if opening_height is None else opening_height
    return collapse_epoch(crown, opening_height=height, reference=reference)
