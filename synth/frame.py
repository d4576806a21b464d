"""Survey-frame errors: the rigid datum and positioning errors of GPR surveys of different days.

A survey's positions come from a total station or GNSS set-up made afresh each
day, so one epoch's whole cloud can sit decimetres and a fraction of a degree
away from another's, with the rock not having moved at all. The topology is
blind to it (a barcode does not change under rigid motion); a displacement
alarm is not. :func:`with_frame_errors` puts such errors on a survey, so the
evaluation can check that gprwarn's movement channel registers them away
(docs/EVALUATION.md, the frame-error campaign).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt

from gprwarn.survey import Survey

#: The issue's bounds: shifts up to 0.5 m, rotations up to 0.5 degrees about the opening.
MAX_SHIFT = 0.5
MAX_ROTATION_DEG = 0.5


@dataclasses.dataclass(frozen=True)
class FrameError:
    """One epoch's rigid error: a rotation about ``pivot`` by ``angle_deg``, then ``shift``."""

    angle_deg: float
    shift: npt.NDArray[np.float64]
    pivot: npt.NDArray[np.float64]

    def apply(self, points: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """The points (rows, 2 or 3 columns; NaN rows stay NaN) as the erring survey saw them."""
        a = math.radians(self.angle_deg)
        turn = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        out = np.array(points, dtype=np.float64, copy=True)
        # About the vertical axis in 3-D: a set-up error turns the plan, not the section.
        out[:, :2] = (out[:, :2] - self.pivot) @ turn.T + self.pivot
        out[:, : len(self.shift)] += self.shift
        return out


def draw_frame_errors(
    n_epochs: int,
    pivot: npt.ArrayLike,
    dims: int,
    rng: np.random.Generator,
    *,
    max_shift: float = MAX_SHIFT,
    max_rotation_deg: float = MAX_ROTATION_DEG,
) -> list[FrameError]:
    """One independent error per epoch: angle uniform in +-max, shift of uniform direction and
    length up to ``max_shift`` (in plan; no vertical shift in 3-D)."""
    out = []
    for _ in range(n_epochs):
        angle = float(rng.uniform(-max_rotation_deg, max_rotation_deg))
        heading = float(rng.uniform(0.0, 2.0 * math.pi))
        length = float(rng.uniform(0.0, max_shift))
        shift = np.zeros(dims)
        shift[:2] = length * math.cos(heading), length * math.sin(heading)
        out.append(FrameError(angle, shift, np.asarray(pivot, dtype=np.float64)[:2]))
    return out


def with_frame_errors(
    survey: Survey,
    seed: int,
    *,
    max_shift: float = MAX_SHIFT,
    max_rotation_deg: float = MAX_ROTATION_DEG,
) -> tuple[Survey, list[FrameError]]:
    """The survey with an independent rigid frame error on every epoch, and the errors.

    The pivot is the opening's centre (the blocks' mean when the file gives no
    opening). Ground truth, times and events are unchanged: the rock did not
    move. The file records the bounds in ``synth_frame_*`` attributes.
    """
    if survey.opening is not None:
        pivot = survey.opening.center
    else:
        pivot = np.nanmean(survey.positions[0], axis=0)[:2]
    rng = np.random.default_rng(seed)
    errors = draw_frame_errors(
        survey.n_epochs,
        pivot,
        survey.dims,
        rng,
        max_shift=max_shift,
        max_rotation_deg=max_rotation_deg,
    )
    positions = np.stack([e.apply(p) for e, p in zip(errors, survey.positions, strict=True)])
    attrs = dict(survey.attrs)
    attrs.update(
        synth_frame_max_shift=float(max_shift),
        synth_frame_max_rotation_deg=float(max_rotation_deg),
        synth_frame_seed=int(seed),
    )
    return dataclasses.replace(survey, positions=positions, attrs=attrs), errors
