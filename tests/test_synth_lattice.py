"""Hexagonal packing, bonds and joint blocks."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from synth.lattice import build_packing, hexagonal_packing
from synth.scene import JointSet, Scene


@given(width=st.floats(5, 40), height=st.floats(5, 40), radius=st.floats(0.3, 1.5))
@settings(max_examples=30, deadline=None)
def test_packing_touches_and_stays_inside(width, height, radius):
    x, y = hexagonal_packing(width, height, radius)
    assert (x >= radius - 1e-9).all() and (x <= width - radius + 1e-9).all()
    assert (y >= radius - 1e-9).all() and (y <= height - radius + 1e-9).all()
    d, _ = cKDTree(np.column_stack([x, y])).query(np.column_stack([x, y]), k=2)
    if len(x) > 1:
        assert d[:, 1] == pytest.approx(2 * radius)  # nearest neighbour touches, no overlap


def test_a_columns_packing_is_the_rows_packing_turned():
    x, y = hexagonal_packing(30.0, 20.0, 1.0, "columns")
    rx, ry = hexagonal_packing(20.0, 30.0, 1.0)
    np.testing.assert_array_equal(x, ry)
    np.testing.assert_array_equal(y, rx)
    assert (x >= 1.0 - 1e-9).all() and (x <= 29.0 + 1e-9).all()
    assert (y >= 1.0 - 1e-9).all() and (y <= 19.0 + 1e-9).all()
    s = Scene(width=30, height=20, particle_radius=1.0, joint_sets=(), lattice="columns")
    p = build_packing(s, np.random.default_rng(0))
    angles = np.degrees(np.arctan2(p.y[p.bond_j] - p.y[p.bond_i], p.x[p.bond_j] - p.x[p.bond_i]))
    angles = np.round(np.mod(angles, 180.0), 6)
    assert set(angles.tolist()) == {30.0, 90.0, 150.0}  # none horizontal
    with pytest.raises(ValueError, match="lattice must be one of rows, columns"):
        Scene(lattice="diagonal")


def test_bonds_are_the_touching_pairs_and_interior_has_six():
    s = Scene(width=30, height=20, particle_radius=1.0, joint_sets=())
    p = build_packing(s, np.random.default_rng(0))
    d = np.hypot(p.x[p.bond_j] - p.x[p.bond_i], p.y[p.bond_j] - p.y[p.bond_i])
    assert d == pytest.approx(2.0)
    assert (p.bond_i < p.bond_j).all()
    count = np.bincount(np.r_[p.bond_i, p.bond_j], minlength=p.n)
    interior = (p.x > 3) & (p.x < 27) & (p.y > 3) & (p.y < 17)
    assert (count[interior] == 6).all()
    assert not p.bond_joint.any()  # no joint set: one block


def test_blocks_follow_the_joint_planes():
    s = Scene(width=60, height=40, particle_radius=0.5)
    p = build_packing(s, np.random.default_rng(0))
    # Two disks share a block exactly when no joint plane of either set lies between them.
    cells = np.stack([js.cell(p.x, p.y) for js in s.joint_sets], axis=1)
    same_cells = (cells[p.bond_i] == cells[p.bond_j]).all(axis=1)
    assert np.array_equal(~same_cells, p.bond_joint)
    # Mean block area near the joint-set value spacing^2 / sin(angle between sets)
    area_per_disk = 2 * math.sqrt(3) * 0.5**2
    sizes = np.bincount(p.block) * area_per_disk
    interior_blocks = np.unique(p.block[(p.x > 10) & (p.x < 50) & (p.y > 10) & (p.y < 30)])
    expected = 25 / math.sin(math.radians(50))
    assert np.median(sizes[interior_blocks]) == pytest.approx(expected, rel=0.25)


def test_strength_scatter_has_unit_mean_and_seeded():
    s = Scene(width=60, height=40, particle_radius=0.5, strength_cv=0.2)
    a = build_packing(s, np.random.default_rng(1)).bond_strength
    b = build_packing(s, np.random.default_rng(1)).bond_strength
    c = build_packing(s, np.random.default_rng(2)).bond_strength
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a.mean() == pytest.approx(1.0, abs=0.02)
    assert a.std() / a.mean() == pytest.approx(0.2, rel=0.1)
    flat = build_packing(s.with_(strength_cv=0.0), np.random.default_rng(1)).bond_strength
    assert (flat == 1.0).all()


def test_joint_set_normal_is_perpendicular_to_the_dip():
    js = JointSet(dip_deg=50.0)
    along = np.array([math.cos(math.radians(50)), math.sin(math.radians(50))])
    assert js.normal() @ along == pytest.approx(0.0, abs=1e-12)
    # Moving along the joint plane stays in the same slab.
    x0, y0 = np.array([1.3]), np.array([2.1])
    assert js.cell(x0, y0)[0] == js.cell(x0 + 3 * along[0], y0 + 3 * along[1])[0]
