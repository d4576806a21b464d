"""synth: a vectorized numpy/scipy discrete element simulator of a blast-loaded tunnel.

A bonded-disk rock mass cut by two joint sets into blocks, brought to gravity
equilibrium, excavated, then hit by repeated surface blasts; every settled
state is one survey epoch of block centroids (docs/SIMULATOR.md).
"""

from synth.blast import STUDY_PEAK_PRESSURE, Pulse
from synth.integrator import Model, SimulationError, SleepPolicy
from synth.run import simulate
from synth.scene import DEFAULT_K0, PRESETS, JointProperties, JointSet, Material, Scene, preset
from synth.stages import DEFAULT_CALIBRATION, Epoch, RunConfig, Simulation

__all__ = [
    "DEFAULT_CALIBRATION",
    "DEFAULT_K0",
    "PRESETS",
    "STUDY_PEAK_PRESSURE",
    "Epoch",
    "JointProperties",
    "JointSet",
    "Material",
    "Model",
    "Pulse",
    "RunConfig",
    "Scene",
    "Simulation",
    "SimulationError",
    "SleepPolicy",
    "preset",
    "simulate",
]
