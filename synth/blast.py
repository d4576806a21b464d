"""The blast load: a triangular pressure pulse on the ground surface."""

from __future__ import annotations

from dataclasses import dataclass

#: The study's equivalent uniform peak load on the surface, P = (2R/L) Pm f(t) (Pa).
STUDY_PEAK_PRESSURE = 1.38e8


@dataclass(frozen=True)
class Pulse:
    """Linear rise to ``peak`` over ``rise`` seconds, linear decay to 0 over ``decay``.

    ``calibration`` scales the study's peak to what our bonded-disk rock needs
    to show the study's damage trend (docs/SIMULATOR.md says how it was chosen);
    the applied peak is ``peak * calibration``.
    """

    peak: float = STUDY_PEAK_PRESSURE
    rise: float = 5e-3
    decay: float = 30e-3
    calibration: float = 1.0

    @property
    def duration(self) -> float:
        return self.rise + self.decay

    @property
    def applied_peak(self) -> float:
        return self.peak * self.calibration

    def __call__(self, t: float) -> float:
        """Pressure (Pa) at ``t`` seconds after the blast's onset."""
        if t <= 0.0 or t >= self.duration:
            return 0.0
        if t < self.rise:
            return self.applied_peak * t / self.rise
        return self.applied_peak * (self.duration - t) / self.decay
