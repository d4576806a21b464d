"""Scene geometry and the moduli-to-stiffness relation."""

import math

import numpy as np
import pytest

from synth.scene import DEFAULT_K0, PRESETS, Scene, preset


def test_defaults_are_the_studys():
    s = Scene()
    assert (s.width, s.height, s.cover) == (140.0, 76.5, 16.0)
    assert (s.opening_width, s.opening_height) == (20.59, 17.49)
    assert [j.dip_deg for j in s.joint_sets] == [50.0, 100.0]
    assert all(j.spacing == 5.0 for j in s.joint_sets)
    # METHOD.md: P-wave 1711 m/s, S-wave 914 m/s from K = 4.17 GPa, G = 1.92 GPa, rho = 2300.
    assert s.rock.p_wave_speed == pytest.approx(1711, abs=1)
    assert s.rock.s_wave_speed == pytest.approx(914, abs=1)


def test_lattice_p_wave_modulus_matches_rock():
    # The relation of DEM_NOTES: (sqrt(3)/4)(3 kn + ks) = (K + 4G/3) t, for any disk size.
    for r in (0.3, 1.0, 2.0):
        s = Scene(particle_radius=r, thickness=2.0)
        kn, ks = s.rock_normal_stiffness(), s.rock_shear_stiffness()
        assert math.sqrt(3) / 4 * (3 * kn + ks) == pytest.approx(s.rock.p_wave_modulus * 2.0)
        assert ks == pytest.approx(s.shear_ratio * kn)
    assert Scene().lattice_p_wave_speed() == pytest.approx(Scene().rock.p_wave_speed)


def test_joint_bond_is_rock_in_series_with_joint():
    s = Scene(particle_radius=0.5)
    kj = s.joints.normal_stiffness * 1.0  # 10 GPa/m over a 1 m x 1 m bond area
    expected = 1 / (1 / s.rock_normal_stiffness() + 1 / kj)
    assert s.joint_normal_stiffness() == pytest.approx(expected)
    assert s.joint_normal_stiffness() < s.rock_normal_stiffness()


def test_disk_density_gives_bulk_density():
    s = Scene()
    packing_fraction = math.pi / (2 * math.sqrt(3))
    assert s.disk_density() * packing_fraction == pytest.approx(s.rock.density)


def test_opening_area_and_crown():
    s = Scene()
    # Monte Carlo-free check: fine grid area against walls + half disk.
    h = 0.02
    xs = np.arange(s.opening_center_x - 11, s.opening_center_x + 11, h)
    ys = np.arange(s.floor_y - 1, s.crown_y + 1, h)
    gx, gy = np.meshgrid(xs, ys)
    area = s.in_opening(gx, gy).sum() * h * h
    half = s.opening_width / 2
    wall = s.opening_height - half
    assert area == pytest.approx(2 * half * wall + math.pi * half**2 / 2, rel=2e-3)
    assert s.crown_y == pytest.approx(s.height - s.cover)
    assert s.opening_center_y == pytest.approx(s.floor_y + s.opening_height / 2)


def test_distance_to_opening():
    s = Scene()
    cx = s.opening_center_x
    assert s.distance_to_opening(np.array([cx]), np.array([s.crown_y + 2.0]))[0] == (
        pytest.approx(2.0)
    )
    assert s.distance_to_opening(np.array([cx + s.opening_width / 2 + 3]), np.array([45.0]))[
        0
    ] == pytest.approx(3.0)
    assert s.distance_to_opening(np.array([cx]), np.array([50.0]))[0] == 0.0


def test_k0_elastic_from_poisson_ratio_and_the_default():
    s = Scene(k0=None)
    k, g = s.rock.bulk_modulus, s.rock.shear_modulus
    nu = (3 * k - 2 * g) / (2 * (3 * k + g))
    assert nu == pytest.approx(0.30, abs=0.005)
    assert s.lateral_stress_ratio == pytest.approx(nu / (1 - nu))
    assert Scene(k0=1.0).lateral_stress_ratio == 1.0
    assert Scene().lateral_stress_ratio == DEFAULT_K0 == 1.5


def test_presets():
    assert set(PRESETS) == {"default", "coarse"}
    assert preset("coarse").particle_radius > preset("default").particle_radius
    with pytest.raises(ValueError, match="unknown preset 'fine'"):
        preset("fine")


def test_a_radius_that_packs_too_many_disks_or_none_is_refused():
    import math

    from synth.scene import MAX_DISKS, Scene

    s = Scene()
    # The radius at which the section holds exactly MAX_DISKS disks.
    edge = math.sqrt(s.width * s.height / (2 * math.sqrt(3) * MAX_DISKS))
    Scene(particle_radius=1.001 * edge)
    with pytest.raises(ValueError, match="would pack about"):
        Scene(particle_radius=0.999 * edge)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="particle_radius"):
            Scene(particle_radius=bad)
