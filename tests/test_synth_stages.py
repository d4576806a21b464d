"""Stages on a small scene: gravity equilibrium, excavation, settling, blast damage."""

import numpy as np
import pytest
from synth_scenes import SMALL

from synth.blast import Pulse
from synth.boundaries import apply_rollers, replace_rollers_by_dashpots
from synth.stages import RunConfig, Simulation


@pytest.mark.parametrize("lattice", ["rows", "columns"])
def test_vertical_stress_at_depth_is_rho_g_h(lattice):
    scene = SMALL.with_(lattice=lattice)
    sim = Simulation(scene, RunConfig())
    m = sim.model
    apply_rollers(m, sim.boundary)
    sim._settle(2.0, "gravity", None)
    p = m.pairs
    top = 0.5 * np.sqrt(3) if lattice == "rows" else 1.0  # half a row, or a radius, above
    surface = m.py.max() + top * SMALL.particle_radius
    for depth in (10.0, 20.0, 30.0):
        if lattice == "columns":
            # Its disks sit at every multiple of a radius below the top: cut between two.
            depth -= 0.5 * SMALL.particle_radius
        y0 = surface - depth
        lo = np.minimum(m.py[p.i], m.py[p.j])
        hi = np.maximum(m.py[p.i], m.py[p.j])
        cross = (lo < y0) & (hi > y0)
        dx, dy = m.px[p.j] - m.px[p.i], m.py[p.j] - m.py[p.i]
        d = np.hypot(dx, dy)
        fn = p.kn * (p.rest - d)
        # Vertical push of the lower disk on the upper one, from the bond forces alone.
        fy_up = np.abs(fn * dy / d) * np.sign(fn)
        sigma = fy_up[cross].sum() / (SMALL.width * SMALL.thickness)
        assert sigma == pytest.approx(SMALL.rock.density * SMALL.gravity * depth, rel=0.10)


def test_settled_scene_does_not_drift_without_blast():
    # The elastic stress state: at the default K0 = 1.5 one bond at the wall foot
    # of this small opening sits at its strength, and breaks (a spall) as soon as
    # damping is off, boundaries swapped or not. What is tested here is the swap.
    scene = SMALL.with_(k0=None)
    sim = Simulation(scene, RunConfig())
    sim.prepare()
    m = sim.model
    x0, y0 = m.px.copy(), m.py.copy()
    rho = scene.rock.density
    replace_rollers_by_dashpots(
        m, sim.boundary, rho * scene.lattice_p_wave_speed(), rho * scene.lattice_s_wave_speed()
    )
    m.local_damping = 0.0
    m.run(0.2)
    assert np.hypot(m.px - x0, m.py - y0).max() < 1e-3
    apply_rollers(m, sim.boundary)
    sim._settle(0.5, "idle", None)
    assert np.hypot(m.px - x0, m.py - y0).max() < 1e-3


def test_excavation_leaves_the_opening_empty_and_blocks_stable():
    sim = Simulation(SMALL, RunConfig())
    e0 = sim.prepare()
    m = sim.model
    assert not SMALL.in_opening(m.px, m.py).any()
    assert e0.event == 0 and e0.crown_displacement < 0.05
    assert e0.centroids.shape == (len(sim.block_ids), 2)
    assert len(np.unique(sim.block_ids)) == len(sim.block_ids)


def test_larger_peak_pressure_never_does_less_damage():
    broken = []
    crown = []
    for cal in (0.002, 0.01, 0.05):
        sim = Simulation(SMALL, RunConfig(pulse=Pulse(calibration=cal), settle_cap=0.5))
        sim.prepare()
        e = sim.blast()
        broken.append(e.broken_fraction)
        crown.append(e.crown_displacement)
    assert broken == sorted(broken) and broken[0] < broken[-1]
    assert crown[0] <= crown[-1]


def test_damage_accumulates_over_identical_blasts():
    sim = Simulation(SMALL, RunConfig(pulse=Pulse(calibration=0.01), settle_cap=0.5))
    sim.prepare()
    fractions = [sim.blast().broken_fraction for _ in range(3)]
    assert fractions == sorted(fractions)
    assert sim.damage.max() > 0


def test_physics_by_name_and_an_unknown_name_refused():
    from synth.stages import PHYSICS, with_physics

    scene, config = with_physics("rigid", SMALL, RunConfig())
    assert scene == SMALL and config == RunConfig()
    scene, config = with_physics("parallel-bond", SMALL, RunConfig(blasts=3))
    assert scene.bond_radius > 0 and config.blasts == 3 and config.settle_cap > 2.0
    assert set(PHYSICS) == {"rigid", "parallel-bond"}
    with pytest.raises(ValueError, match="unknown physics 'elastic'"):
        with_physics("elastic", SMALL, RunConfig())


def test_parallel_bond_settling_ends_on_its_tolerance():
    # The shipped physics ends this scene's settle phases on the 2 s cap (a disk on a
    # single bond swings about it); with bonds that carry a moment and contacts that
    # resist rolling the same blasts settle on the kinetic-energy tolerance.
    from synth.stages import with_physics

    scene, config = with_physics(
        "parallel-bond", SMALL, RunConfig(pulse=Pulse(calibration=0.01), blasts=3)
    )
    sim = Simulation(scene, config)
    sim.prepare()
    epochs = [sim.blast() for _ in range(3)]
    assert all(e.settled for e in epochs), [e.settle_time for e in epochs]
    assert all(e.settle_time < config.settle_cap for e in epochs)
