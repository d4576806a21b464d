"""The pair force law: springs, dashpots, friction, bond strength; the time-step bound."""

import math

import numpy as np
import pytest
from scipy.linalg import eigh

from synth.contacts import (
    Bonds,
    ContactLaw,
    build_pairs,
    critical_time_step,
    gershgorin_omega2,
    pair_forces,
)
from synth.integrator import Model

KN = 1.0e9


def law(zeta=0.0, mu=0.5):
    # Bonds with a moment (the parallel bond): without one the moment's tests are moot,
    # and the other cases here neither bend a bond nor depend on it.
    return ContactLaw(KN, 0.25 * KN, mu, KN, 0.25 * KN, mu, damping_ratio=zeta, bond_radius=1.0)


def no_bonds():
    z = np.zeros(0, dtype=np.int64)
    f = np.zeros(0)
    return Bonds(z, z, f, f, f, f, f, f)


def one_bond(tension=1e5, cohesion=1e5, rest=2.0):
    i, j = np.array([0]), np.array([1])
    return Bonds(
        i,
        j,
        np.array([KN]),
        np.array([0.25 * KN]),
        np.array([tension]),
        np.array([cohesion]),
        np.array([math.tan(math.radians(30))]),
        np.array([rest]),
    )


def two_disks(bonds, gap=0.0, zeta=0.0):
    return Model(np.array([0.0, 2.0 + gap]), np.array([0.0, 0.0]), 1.0, 2500.0, bonds, law(zeta))


@pytest.mark.parametrize("zeta", [0.0, 0.05, 0.2, 0.5])
def test_two_disk_collision_restitution_is_analytic(zeta):
    m = two_disks(no_bonds(), gap=0.01, zeta=zeta)
    m.dt = m.dt / 100  # ~300 steps per contact: the analytic value is for continuous time
    v0 = 1.0
    m.vx[:] = [v0, -v0]
    m.run(0.02)
    rel = m.vx[1] - m.vx[0]
    expected = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    # Symplectic Euler with an explicit dashpot is first order: 1 % at ~300 steps per contact.
    assert rel / (2 * v0) == pytest.approx(expected, rel=1e-2)
    # Linear momentum is untouched by the collision.
    assert m.momentum()[0] == pytest.approx(0.0, abs=1e-9 * m.mass[0])


def test_newtons_third_law_and_zero_net_moment():
    rng = np.random.default_rng(3)
    x, y = rng.uniform(0, 6, 12), rng.uniform(0, 6, 12)
    m = Model(x, y, rng.uniform(0.8, 1.2, 12), 2500.0, no_bonds(), law(0.1))
    m.vx, m.vy, m.w = rng.normal(size=12), rng.normal(size=12), rng.normal(size=12)
    m.pairs.fs = rng.normal(size=len(m.pairs)) * 1e5
    m.pairs.ms = rng.normal(size=len(m.pairs)) * 1e5  # a pure couple: no net force
    fx, fy, tq, _ = pair_forces(m.pairs, m.px, m.py, m.vx, m.vy, m.w, m.r, 1e-4, 12)
    scale = np.abs(fx).max()
    assert fx.sum() == pytest.approx(0.0, abs=1e-9 * scale)
    assert fy.sum() == pytest.approx(0.0, abs=1e-9 * scale)
    moment = np.sum(m.px * fy - m.py * fx) + tq.sum()
    assert moment == pytest.approx(0.0, abs=1e-9 * scale * 6)


def test_force_buffers_carry_no_state_between_steps():
    # pair_forces keeps its temporaries with the pair list; a fresh copy of the
    # list (no buffers) must give the same forces and shear state at every step,
    # and a step's results must not be overwritten by the next step.
    rng = np.random.default_rng(4)
    x, y = rng.uniform(0, 8, 30), rng.uniform(0, 8, 30)
    m = Model(x, y, rng.uniform(0.8, 1.2, 30), 2500.0, no_bonds(), law(0.1))
    everything = np.arange(len(m.pairs))
    earlier, kept = None, None
    for _ in range(4):
        m.vx, m.vy, m.w = rng.normal(size=30), rng.normal(size=30), rng.normal(size=30)
        fresh = m.pairs.take(everything)
        got = pair_forces(m.pairs, m.px, m.py, m.vx, m.vy, m.w, m.r, 1e-4, 30)
        want = pair_forces(fresh, m.px, m.py, m.vx, m.vy, m.w, m.r, 1e-4, 30)
        for a, b in zip(got[:3], want[:3], strict=True):
            assert np.array_equal(a, b)
        assert np.array_equal(m.pairs.fs, fresh.fs)
        if earlier is not None:
            assert np.array_equal(earlier[0], kept)
            assert not np.array_equal(earlier[0], got[0])
        earlier, kept = got, got[0].copy()
        m.px += 0.01 * rng.normal(size=30)


def test_bond_breaks_in_tension_at_its_strength_and_never_heals():
    m = two_disks(one_bond(tension=1e5))
    stretch = 1e5 / KN
    m.px[1] = 2.0 + 0.99 * stretch
    pair_forces(m.pairs, m.px, m.py, m.vx, m.vy, m.w, m.r, 0.0, 2)
    assert m.pairs.bonded.all()
    m.px[1] = 2.0 + 1.01 * stretch
    _, _, _, broke = pair_forces(m.pairs, m.px, m.py, m.vx, m.vy, m.w, m.r, 0.0, 2)
    assert list(broke) == [0] and not m.pairs.bonded.any()
    m.sync_bonds()
    assert not m.bonds.intact.any()
    # Pushed back into contact it is a frictional contact, not a bond.
    m.px[1] = 2.0 - 1e-4
    m.pairs = m._rebuild(m.pairs)
    fx, _, _, _ = pair_forces(m.pairs, m.px, m.py, m.vx, m.vy, m.w, m.r, 0.0, 2)
    assert not m.pairs.bonded.any() and fx[1] == pytest.approx(KN * 1e-4)
    m.px[1] = 2.0 + 0.5 * stretch
    fx, _, _, _ = pair_forces(m.pairs, m.px, m.py, m.vx, m.vy, m.w, m.r, 0.0, 2)
    assert fx[1] == 0.0  # no tension any more


def test_bond_shear_strength_is_mohr_coulomb():
    cohesion, tan_phi = 1e5, math.tan(math.radians(30))
    m = two_disks(one_bond(tension=1e9, cohesion=cohesion))
    compress = 2e5 / KN
    m.px[1] = 2.0 - compress  # normal force 2e5 N
    limit = cohesion + 2e5 * tan_phi
    m.pairs.fs[:] = 0.999 * limit
    pair_forces(m.pairs, m.px, m.py, m.vx, m.vy, m.w, m.r, 0.0, 2)
    assert m.pairs.bonded.all()
    m.pairs.fs[:] = 1.001 * limit
    pair_forces(m.pairs, m.px, m.py, m.vx, m.vy, m.w, m.r, 0.0, 2)
    assert not m.pairs.bonded.any()
    # What is left is Coulomb friction: |fs| capped at fn tan(phi).
    assert abs(m.pairs.fs[0]) == pytest.approx(2e5 * tan_phi)


def test_bond_breaks_at_its_bending_strength():
    # A bond of width 2 R carrying moment M alone has edge stress 3 M / (2 R^2 t), so it
    # breaks at M = T R / 3 for a tensile force limit T = sigma_t 2 R t (beam theory).
    tension, radius = 1e5, 1.0
    m = two_disks(one_bond(tension=tension, cohesion=1e12))
    m_crit = tension * radius / 3.0
    assert m.pairs.kr[0] == pytest.approx(KN * radius**2 / 3.0)
    m.pairs.ms[:] = 0.999 * m_crit
    pair_forces(m.pairs, m.px, m.py, m.vx, m.vy, m.w, m.r, 0.0, 2)
    assert m.pairs.bonded.all()
    m.pairs.ms[:] = 1.001 * m_crit
    _, _, _, broke = pair_forces(m.pairs, m.px, m.py, m.vx, m.vy, m.w, m.r, 0.0, 2)
    assert list(broke) == [0]
    # Broken, with no rolling resistance in this law and no normal force, it carries none.
    assert m.pairs.ms[0] == 0.0 and m.pairs.kr[0] == 0.0
    # Bending and tension add at the edge: half the force limit leaves half the moment.
    m = two_disks(one_bond(tension=tension, cohesion=1e12))
    m.px[1] = 2.0 + 0.5 * tension / KN
    m.pairs.ms[:] = 0.51 * m_crit
    _, _, _, broke = pair_forces(m.pairs, m.px, m.py, m.vx, m.vy, m.w, m.r, 0.0, 2)
    assert list(broke) == [0]


def cantilever(n_disks, radius=1.0):
    x = 2.0 * radius * np.arange(n_disks)
    i = np.arange(n_disks - 1)
    ones = np.ones(n_disks - 1)
    bonds = Bonds(
        i, i + 1, KN * ones, 0.25 * KN * ones, 1e12 * ones, 1e12 * ones, ones, 2 * radius * ones
    )
    m = Model(x, np.zeros(n_disks), radius, 2500.0, bonds, law())
    m.free_x[0] = m.free_y[0] = m.free_w[0] = 0.0  # clamped root
    return m


def test_a_bonded_cantilever_deflects_as_the_beam_of_its_springs():
    # Tip load P on a chain of N bonded disks clamped at the first. Statics: every bond
    # carries shear P and, at its contact point a_k from the tip, the moment P a_k; so
    # each bending spring turns by P a_k / kb, each shear spring slides P / ks, and the
    # disks' rotations move the contact points by r theta. Summed, that is the tip's
    # deflection, computed here by hand from the two spring constants alone.
    n, r, load = 8, 1.0, 1e4
    m = cantilever(n, r)
    m.ext_fy[-1] = -load
    m.local_damping = 0.7
    m.run(20.0)
    kb, ks = KN * r**2 / 3.0, 0.25 * KN
    arms = 2 * (n - 1) * r - (2 * np.arange(1, n) - 1) * r
    theta = np.concatenate([[0.0], np.cumsum(load * arms / kb)])
    steps = r * (theta[:-1] + theta[1:]) + load / ks
    assert -(m.py[-1] - m.py[0]) == pytest.approx(steps.sum(), rel=1e-3)
    assert -m.w.sum() == pytest.approx(0.0, abs=1e-9)  # at rest
    # Euler-Bernoulli's P L^3 / (3 EI) with EI = kb (2 r) is the bending part's
    # continuum limit: the discrete chain is within 3 % at eight disks.
    bending = r * (theta[:-1] + theta[1:]).sum()
    length = 2 * (n - 1) * r
    assert bending == pytest.approx(load * length**3 / (3 * kb * 2 * r), rel=0.03)


def test_a_bonded_cantilever_breaks_at_the_root_at_its_bending_strength():
    n, r, tension = 6, 1.0, 1e5
    root_arm = 2 * (n - 1) * r - r
    p_crit = tension * r / 3.0 / root_arm  # shear capacity set far above: bending decides
    for factor, survives in ((0.98, True), (1.02, False)):
        m = cantilever(n, r)
        m.bonds.tension[:] = tension
        m.pairs = m._rebuild(None)
        m.local_damping = 0.7
        # Loaded quasi-statically (ramped, damped), so the moment is the static one.
        for step in np.linspace(0.0, 1.0, 101)[1:]:
            m.ext_fy[-1] = -step * factor * p_crit
            m.run(0.2)
        m.run(5.0)
        assert bool(m.bonds.intact[0]) is survives
        assert m.bonds.intact[1:].all()


ROLL_R, FLAT_R, G, V0 = 0.5, 1e4, 9.81, 0.5


def rolling_disk(mu_r):
    """A disk of radius 0.5 m rolling without slip at V0 on a flat: a fixed 10 km disk."""
    lw = ContactLaw(KN, 0.25 * KN, 1.0, KN, 0.25 * KN, 1.0, rolling_friction=mu_r)
    sink = 2500.0 * math.pi * ROLL_R**2 * G / KN  # start at the static overlap: no bounce
    m = Model(
        np.array([0.0, 0.0]),
        np.array([-FLAT_R, ROLL_R - sink]),
        np.array([FLAT_R, ROLL_R]),
        2500.0,
        no_bonds(),
        lw,
        gravity=G,
    )
    m.free_x[0] = m.free_y[0] = m.free_w[0] = 0.0
    m.vx[1], m.w[1] = V0, -V0 / ROLL_R
    return m


@pytest.mark.parametrize("mu_r", [0.05, 0.1, 0.2])
def test_a_rolling_disk_stops_where_rolling_resistance_has_taken_its_energy(mu_r):
    # Against a constant moment mu_r R_eff m g: (m + I / r^2) a = -mu_r R_eff m g / r,
    # so it stops after d = 3 v0^2 r / (4 mu_r R_eff g).
    m = rolling_disk(mu_r)
    r_eff = ROLL_R * FLAT_R / (ROLL_R + FLAT_R)
    expected = 3 * V0**2 * ROLL_R / (4 * mu_r * r_eff * G)
    farthest = 0.0
    while m.t < 3.0:
        m.run(0.01)
        farthest = max(farthest, m.px[1])
    assert farthest == pytest.approx(expected, rel=0.02)
    # Stopped: what is left is a rocking on the elastic rolling spring (this law has no
    # rolling dashpot; the settle phases' local damping takes it out).
    assert abs(m.vx[1]) < 0.02 * V0


def test_without_rolling_resistance_a_disk_rolls_on():
    m = rolling_disk(0.0)
    m.run(1.0)
    assert m.vx[1] == pytest.approx(V0, rel=1e-3)


def test_neighbour_list_keeps_state_by_pair_key():
    rng = np.random.default_rng(0)
    x, y = rng.uniform(0, 10, 30), rng.uniform(0, 10, 30)
    m = Model(x, y, 1.0, 2500.0, no_bonds(), law())
    m.pairs.fs = np.arange(len(m.pairs), dtype=float)
    keys = m.pairs.i * 30 + m.pairs.j
    rebuilt = build_pairs(m.px, m.py, m.r, m.mass, m.group, m.bonds, m.law, m.skin, m.pairs)
    assert np.array_equal(rebuilt.i * 30 + rebuilt.j, keys)
    assert np.array_equal(rebuilt.fs, m.pairs.fs)
    # Brute force: the list holds every pair within 2 r + skin.
    d = np.hypot(x[:, None] - x[None], y[:, None] - y[None])
    ii, jj = np.nonzero(np.triu(d < 2.0 + m.skin, 1))
    assert set(zip(ii, jj, strict=True)) == set(zip(rebuilt.i, rebuilt.j, strict=True))


def test_gershgorin_bounds_the_true_highest_frequency():
    # Dense eigenvalues of the assembled mass-normalised stiffness of a small bonded patch.
    from synth.lattice import build_packing
    from synth.scene import Scene
    from synth.stages import contact_law, make_bonds

    s = Scene(
        width=8, height=7, particle_radius=1.0, strength_cv=0.0, gravity=0.0, bond_radius=1.0
    )
    p = build_packing(s, np.random.default_rng(0))
    m = Model(p.x, p.y, p.radius, s.disk_density(), make_bonds(s, p), contact_law(s, 0.0), p.block)
    n = m.n
    k = np.zeros((3 * n, 3 * n))
    pairs = m.pairs
    assert (pairs.kr[pairs.bonded] > 0).all()  # the bonds' bending springs are in the bound
    for i, j, kn, ks, kr in zip(pairs.i, pairs.j, pairs.kn, pairs.ks, pairs.kr, strict=True):
        dx, dy = m.px[j] - m.px[i], m.py[j] - m.py[i]
        d = math.hypot(dx, dy)
        nx, ny = dx / d, dy / d
        idx = [3 * i, 3 * i + 1, 3 * i + 2, 3 * j, 3 * j + 1, 3 * j + 2]
        a_n = np.array([-nx, -ny, 0, nx, ny, 0])
        a_s = np.array([ny, -nx, -m.r[i], -ny, nx, -m.r[j]])
        a_r = np.array([0, 0, -1, 0, 0, 1])
        k[np.ix_(idx, idx)] += (
            kn * np.outer(a_n, a_n) + ks * np.outer(a_s, a_s) + kr * np.outer(a_r, a_r)
        )
    mass = np.repeat(np.c_[m.mass, m.mass, m.inertia], 1, axis=0).reshape(-1)
    omega2_true = eigh(k, np.diag(mass), eigvals_only=True).max()
    bound = gershgorin_omega2(m.pairs, m.px, m.py, m.r, m.mass, m.inertia, n)
    assert omega2_true <= bound <= 4 * omega2_true
    assert critical_time_step(bound) == pytest.approx(2 / math.sqrt(bound))
