"""Whole sequences: a blast campaign or a quiet site, as a survey."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from gprwarn.survey import Survey
from synth.output import epochs_to_survey
from synth.scene import Scene
from synth.stages import Epoch, RunConfig, Simulation


def simulate(
    scene: Scene,
    config: RunConfig | None = None,
    *,
    epochs: int | None = None,
    site_id: str = "synth",
    noise: float = 0.02,
    missing_fraction: float = 0.0,
    on_epoch: Callable[[Epoch], None] | None = None,
    progress: Callable[[int, float], None] | None = None,
) -> Survey:
    """Run a blast sequence (or a quiet site) and return its survey.

    Parameters
    ----------
    config
        ``config.blasts`` blasts after the natural state (epoch 0).
    epochs
        Only with ``config.blasts == 0``: survey the same settled rock this many
        times, noise only (a quiet site, for false-alarm tests).
    on_epoch
        Called with each epoch as it is ready.
    progress
        Called as ``progress(blast, fraction)`` during each blast.
    """
    config = config or RunConfig()
    if epochs is not None and config.blasts != 0:
        raise ValueError("epochs is for a quiet site only (blasts = 0)")
    sim = Simulation(scene, config)
    first = sim.prepare()
    if on_epoch is not None:
        on_epoch(first)
    states = [first]
    if config.blasts == 0:
        states = [first] * (epochs or 1)
        for e in states[1:]:
            if on_epoch is not None:
                on_epoch(e)
    for k in range(1, config.blasts + 1):
        report = None if progress is None else (lambda f, k=k: progress(k, f))
        epoch = sim.blast(report)
        states.append(epoch)
        if on_epoch is not None:
            on_epoch(epoch)
    attrs = {
        "source": "synth bonded-disk DEM",
        "synth_particles": int(sim.model.n),
        "synth_particle_radius": float(scene.particle_radius),
        "synth_peak_pressure": float(config.pulse.peak),
        "synth_calibration": float(config.pulse.calibration),
        "synth_k0": float(scene.lateral_stress_ratio),
        "synth_bond_radius": float(scene.bond_radius),
        "synth_rolling_friction": float(scene.rolling_friction),
        "synth_lattice": scene.lattice,
        "synth_damage_threshold": float(config.damage_threshold),
        "synth_damage_rate": float(config.damage_rate),
        "synth_seed": int(config.seed),
        "synth_blasts": int(config.blasts),
    }
    return epochs_to_survey(
        scene,
        states,
        sim.block_ids,
        site_id=site_id,
        noise=noise,
        missing_fraction=missing_fraction,
        seed=config.seed,
        attrs=attrs,
    )


def study_trend(crown: npt.ArrayLike, *, onset: tuple[int, int] = (5, 8)) -> dict[str, bool]:
    """Whether a crown-displacement series (blast 0..N) has the study's shape.

    The documented criterion (docs/SIMULATOR.md), each a named check:

    - ``monotonic``: no epoch falls more than 2 % of the final value below the
      one before (rubble may shuffle; the trend may not reverse);
    - ``creep``: the mean increment over blasts 1-4 is under a quarter of the
      mean increment over the later blasts;
    - ``jump``: some blast in ``onset`` (5-8) adds at least 5 times the mean
      early increment;
    - ``growth``: after the jump the displacement keeps growing by at least as
      much again as the jump added.

    The study's own Table 5 passes all four (tested).
    """
    c = np.asarray(crown, dtype=np.float64)
    if len(c) < 9:
        raise ValueError("the study's shape needs blasts 0 to at least 8")
    inc = np.diff(c)
    early = max(float(inc[:4].mean()), 1e-12)
    late = float(inc[4:].mean())
    lo, hi = onset
    k = lo - 1 + int(np.argmax(inc[lo - 1 : hi]))
    return {
        "monotonic": bool((inc >= -0.02 * abs(c[-1])).all()),
        "creep": early < 0.25 * late,
        "jump": bool(inc[k] >= 5 * early),
        "growth": bool(c[-1] - c[k + 1] >= inc[k]),
    }
