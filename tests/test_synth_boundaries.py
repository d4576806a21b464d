"""Wave speed through the bonded mass and the absorbing (Lysmer-Kuhlemeyer) boundary."""

import math

import numpy as np
import pytest

from synth.boundaries import find_boundary
from synth.integrator import Model
from synth.lattice import build_packing
from synth.scene import Scene
from synth.stages import contact_law, make_bonds

SCENE = Scene(
    width=150.0, height=9.0, particle_radius=1.0, strength_cv=0.0, gravity=0.0, joint_sets=()
)


def strip(scene=SCENE):
    p = build_packing(scene, np.random.default_rng(0))
    bonds = make_bonds(scene, p)
    bonds.rest = np.hypot(p.x[p.bond_j] - p.x[p.bond_i], p.y[p.bond_j] - p.y[p.bond_i])
    bonds.tension[:] = np.inf
    bonds.cohesion[:] = np.inf
    m = Model(p.x, p.y, p.radius, scene.disk_density(), bonds, contact_law(scene, 0.0), p.block)
    # Uniaxial strain: no vertical motion anywhere, so the wave is a plane P wave.
    m.free_y[:] = 0.0
    return m, find_boundary(m.px, m.py, scene.particle_radius, scene.lattice)


def pulse_on_left(m, b, peak=1e6, duration=0.02):
    def load(t):
        return peak * max(0.0, 1 - abs(2 * t / duration - 1))  # triangle, 20 ms

    m.load_ids = b.left
    m.load_len = np.full(len(b.left), b.side_length)
    m.pressure = load
    # The blast machinery pushes down (-y); here the load pushes +x: swap components.
    return load


def run_pulse(m, b, duration, absorb):
    load = pulse_on_left(m, b)
    base = m.ext_fx
    if absorb:
        rho_cp = SCENE.rock.density * SCENE.lattice_p_wave_speed()
        m.dash_x[b.right] = rho_cp * b.side_length * SCENE.thickness
    m.pressure = None
    samples = []
    t = 0.0
    while t < duration:
        m.ext_fx = base.copy()
        m.ext_fx[b.left] += load(t) * b.side_length * SCENE.thickness
        m.run(m.dt)
        t = m.t
        samples.append((t, m.kinetic_energy() + m.strain_energy(), m.vx.copy()))
    return samples


@pytest.mark.parametrize("lattice", ["rows", "columns"])
def test_p_wave_speed_matches_the_rocks(lattice):
    m, b = strip(SCENE.with_(lattice=lattice))
    samples = run_pulse(m, b, 0.07, absorb=False)
    x = m.px
    # Arrival at two stations: the time the particle velocity peaks there.
    stations = [30.0, 90.0]
    arrivals = []
    for xs in stations:
        near = np.abs(x - xs) < 1.1
        v = np.array([s[2][near].mean() for s in samples])
        arrivals.append(samples[int(np.argmax(v))][0])
    speed = (stations[1] - stations[0]) / (arrivals[1] - arrivals[0])
    expected = math.sqrt(SCENE.rock.p_wave_modulus / SCENE.rock.density)  # 1711 m/s
    assert speed == pytest.approx(expected, rel=0.10)


@pytest.mark.parametrize("lattice", ["rows", "columns"])
def test_absorbing_boundary_takes_most_of_the_pulse(lattice):
    m, b = strip(SCENE.with_(lattice=lattice))
    cp = SCENE.lattice_p_wave_speed()
    # The 20 ms pulse is 34 m long; at 0.045 s it is all inside, clear of both ends.
    samples = run_pulse(m, b, (SCENE.width + 40) / cp + 0.03, absorb=True)
    t = np.array([s[0] for s in samples])
    e = np.array([s[1] for s in samples])
    incident = e[np.searchsorted(t, 0.045)]
    reflected = e[-1]
    # What is left after the pulse met the dashpots (it would bounce back whole off a
    # free end): measured 0.2 % of the incident energy.
    assert reflected < 0.01 * incident
    free, bf = strip(SCENE.with_(lattice=lattice))
    e_free = run_pulse(free, bf, (SCENE.width + 40) / cp + 0.03, absorb=False)[-1][1]
    assert e_free > 0.9 * incident  # without dashpots the energy stays in the strip


def test_a_columns_packing_has_its_sides_bottom_and_top():
    """The turned packing's boundary: its first and last columns, each column's ends."""
    scene = Scene(width=30.0, height=20.0, particle_radius=1.0, joint_sets=(), lattice="columns")
    p = build_packing(scene, np.random.default_rng(0))
    b = find_boundary(p.x, p.y, 1.0, "columns")
    np.testing.assert_array_equal(np.sort(b.left), np.flatnonzero(np.isclose(p.x, p.x.min())))
    np.testing.assert_array_equal(np.sort(b.right), np.flatnonzero(np.isclose(p.x, p.x.max())))
    columns = np.unique(np.round(p.x, 6))
    assert len(b.bottom) == len(b.top) == len(columns)
    for ends, pick in ((b.bottom, np.argmin), (b.top, np.argmax)):
        for i in ends:
            same = np.flatnonzero(np.isclose(p.x, p.x[i]))
            assert i == same[pick(p.y[same])]
    assert (b.side_length, b.row_length) == (2.0, pytest.approx(math.sqrt(3.0)))
