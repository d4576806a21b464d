"""Registration and movement statistics (gprwarn.movement), against independent values.

Known transforms are built here from angles and axes, the null distributions
are sampled here by Monte Carlo with fixed seeds, and the thresholds are
checked against closed forms and brute force, never against the module's own
earlier output.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gprwarn import movement as mv
from gprwarn.core.state import CONVERGENCE_Z, describe_unusable

pytestmark = pytest.mark.usefixtures("single_threaded_blas")


def rot2(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def rot3(axis, deg: float) -> np.ndarray:
    """Rodrigues' formula, written out: an independent 3-D rotation."""
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    a = math.radians(deg)
    return np.eye(3) + math.sin(a) * kx + (1 - math.cos(a)) * kx @ kx


def far_field(rng, n: int, dims: int, inner=30.0, outer=60.0) -> np.ndarray:
    """Anchors in an annulus (a shell's equator band in 3-D) around the origin."""
    ang = rng.uniform(0, 2 * np.pi, n)
    r = rng.uniform(inner, outer, n)
    xy = np.c_[r * np.cos(ang), r * np.sin(ang)]
    return xy if dims == 2 else np.c_[xy, rng.uniform(-20, 20, n)]


def ring(k: int, dims: int, radius=10.0) -> np.ndarray:
    ang = np.linspace(0, 2 * np.pi, k, endpoint=False)
    xy = np.c_[radius * np.cos(ang), radius * np.sin(ang)]
    return xy if dims == 2 else np.c_[xy, np.linspace(-2, 2, k)]


def rigid(dims: int, deg: float, shift) -> tuple[np.ndarray, np.ndarray]:
    r = rot2(deg) if dims == 2 else rot3([1.0, -2.0, 0.5], deg)
    return r, np.asarray(shift, dtype=float)[:dims]


# -- thresholds ---------------------------------------------------------------------------


@pytest.mark.parametrize("k, p", [(42, 1 / 15000), (1, 1e-3), (10, 0.05)])
def test_max_z_threshold_in_2d_is_the_closed_form(k, p):
    # P(chi_2 > t) = exp(-t^2/2); 1 - (1 - q)^k = p.
    q = 1 - (1 - p) ** (1 / k)
    assert mv.max_z_threshold(k, 2, p) == pytest.approx(math.sqrt(-2 * math.log(q)), rel=1e-9)


def test_max_z_threshold_in_3d_satisfies_the_chi3_tail():
    # P(chi_3 > t) = erfc(t/sqrt2) + sqrt(2/pi) t exp(-t^2/2).
    k, p = 42, 1 / 15000
    t = mv.max_z_threshold(k, 3, p)
    tail = math.erfc(t / math.sqrt(2)) + math.sqrt(2 / math.pi) * t * math.exp(-t * t / 2)
    assert 1 - (1 - tail) ** k == pytest.approx(p, rel=1e-6)


def test_the_42_block_thresholds_are_near_bonferronis():
    assert mv.MOVE_MAX_Z_2D == pytest.approx(math.sqrt(2 * math.log(42 * 15000)), abs=1e-4)
    assert 5.3 < mv.MOVE_MAX_Z_3D < 5.6
    assert math.erfc(CONVERGENCE_Z / math.sqrt(2)) / 2 == pytest.approx(3.17e-5, rel=0.01)


@pytest.mark.parametrize("dims", [1, 2, 3])
def test_max_z_threshold_matches_brute_force(dims):
    # 100000 epochs of 42 blocks: the exceedance rate of the p = 0.01 threshold is
    # binomial, standard deviation 3.1e-4; 5 of them is the tolerance.
    k, p, n = 42, 0.01, 100_000
    rng = np.random.default_rng(11)
    z = np.sqrt((rng.standard_normal((n, k, dims)) ** 2).sum(axis=2)).max(axis=1)
    rate = float((z > mv.max_z_threshold(k, dims, p)).mean())
    assert abs(rate - p) < 5 * math.sqrt(p * (1 - p) / n)


def test_max_z_threshold_refuses_nonsense():
    for args in [(0, 2, 0.1), (42, 0, 0.1), (42, 2, 0.0), (42, 2, 1.0)]:
        with pytest.raises(ValueError):
            mv.max_z_threshold(*args)


# -- anchors --------------------------------------------------------------------------------


def test_choose_anchors_takes_the_farthest_detected_non_region_blocks():
    pos = np.array([[1.0, 0], [0, 5], [9, 0], [0, -9], [3, 4], [np.nan, np.nan], [20, 0]])
    ids = np.array([10, 11, 12, 13, 14, 15, 16])
    got = mv.choose_anchors(pos, ids, [0.0, 0.0], region_ids=[16, 10], max_anchors=3)
    # 16 is in the region, 15 undetected; 12 and 13 tie at 9 m: the smaller id first.
    assert got.tolist() == [12, 13, 11]
    assert got.dtype == np.int64


def test_choose_anchors_returns_what_there_is_when_few_are_outside_the_region():
    pos = np.array([[1.0, 0], [0, 2], [3, 0]])
    got = mv.choose_anchors(pos, [1, 2, 3], [0.0, 0.0], region_ids=[1, 2], max_anchors=64)
    assert got.tolist() == [3]
    assert mv.choose_anchors(pos, [1, 2, 3], None, region_ids=[1, 2, 3]).size == 0


def test_positions_of_puts_rows_in_the_wanted_order_with_nan_for_absent_blocks():
    pos = np.array([[1.0, 1], [2, 2], [3, 3]])
    got = mv.positions_of(pos, [30, 10, 20], [20, 99, 30])
    np.testing.assert_array_equal(got[[0, 2]], [[3, 3], [1, 1]])
    assert np.isnan(got[1]).all()


def test_pair_sigma_is_the_rms_of_the_two():
    assert mv.pair_sigma(0.03, 0.04) == pytest.approx(math.sqrt((0.0009 + 0.0016) / 2))
    assert mv.pair_sigma(None, 0.02) is None
    assert mv.pair_sigma(0.02, math.nan) is None


# -- registration: exact recovery -----------------------------------------------------------


@pytest.mark.parametrize("dims", [2, 3])
@pytest.mark.parametrize("offset", [0.0, 1e6])
def test_a_known_rigid_motion_is_recovered_exactly_from_noise_free_anchors(dims, offset):
    rng = np.random.default_rng(dims)
    reference = far_field(rng, 40, dims) + offset
    r, t = rigid(dims, 37.0, [0.4, -0.3, 0.2])
    # The epoch's frame: reference = current @ r.T + t.
    current = (reference - t) @ r
    reg = mv.register(reference, current, sigma=0.01)
    assert reg.ok, reg.reason
    np.testing.assert_allclose(reg.rotation, r, atol=1e-12)
    np.testing.assert_allclose(reg.apply(current), reference, atol=1e-6, rtol=0)
    assert reg.n_anchors == reg.n_offered == 40
    assert reg.angle_deg == pytest.approx(37.0, abs=1e-9)
    assert np.linalg.det(reg.rotation) == pytest.approx(1.0)


@pytest.mark.parametrize("dims", [2, 3])
def test_float32_input_is_computed_in_float64(dims):
    rng = np.random.default_rng(5)
    reference = far_field(rng, 30, dims) + 500.0
    r, t = rigid(dims, 0.4, [0.3, 0.2, -0.1])
    current32 = ((reference - t) @ r).astype(np.float32)
    reference32 = reference.astype(np.float32)
    reg = mv.register(reference32, current32, sigma=np.float32(0.001))
    assert reg.ok, reg.reason
    assert reg.rotation.dtype == np.float64
    # float32 holds 560 m to 3e-5 m: the recovery is that good and no better.
    np.testing.assert_allclose(reg.rotation, r, atol=1e-6)
    np.testing.assert_allclose(reg.apply(current32), reference32, atol=2e-4, rtol=0)


def test_shift_at_the_centre_is_the_frame_offset_there():
    rng = np.random.default_rng(3)
    reference = far_field(rng, 30, 2)
    center = np.array([2.0, -1.0])
    r, t = rigid(2, 0.5, [0.3, -0.2])
    current = (reference - t) @ r
    reg = mv.register(reference, current, 0.01)
    # The transform takes a point p to r p + t, so it moves the centre by r c + t - c.
    np.testing.assert_allclose(reg.shift_at(center), r @ center + t - center, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    deg=st.floats(-180, 180),
    tx=st.floats(-1e3, 1e3),
    ty=st.floats(-1e3, 1e3),
    seed=st.integers(0, 2**16),
)
def test_registering_a_rigidly_moved_cloud_undoes_the_motion(deg, tx, ty, seed):
    rng = np.random.default_rng(seed)
    points = far_field(rng, 12, 2)
    moved = points @ rot2(deg).T + [tx, ty]
    reg = mv.register(points, moved, sigma=0.01)
    assert reg.ok, reg.reason
    np.testing.assert_allclose(reg.apply(moved), points, atol=1e-7)


# -- registration: noise and outliers -------------------------------------------------------


@pytest.mark.parametrize("dims", [2, 3])
def test_the_fits_error_under_noise_has_the_least_squares_spread(dims):
    # 300 noisy registrations of the same anchors: the spread of the fitted transform
    # at the anchors' centroid is s/sqrt(n) per coordinate, that of the rotation the
    # covariance the registration states; both within 15 % (300 samples of a variance
    # have a relative standard error of about 8 %).
    rng = np.random.default_rng(20 + dims)
    sigma, n = 0.05, 40
    s = math.sqrt(2) * sigma
    reference = far_field(rng, n, dims)
    r, t = rigid(dims, 0.3, [0.2, 0.1, -0.3])
    clean = (reference - t) @ r
    centroid = reference.mean(axis=0)
    shifts, angles, covs = [], [], []
    for _ in range(300):
        current = clean + rng.normal(0, s, clean.shape)
        reg = mv.register(reference, current, sigma)
        assert reg.ok and reg.n_anchors >= n - 1
        shifts.append(reg.apply(clean.mean(axis=0)) - centroid)
        angles.append(reg.angle_deg - 0.3 if dims == 2 else 0.0)
        covs.append(reg.rotation_cov[0, 0] if dims == 2 else 0.0)
    shifts = np.array(shifts)
    assert np.abs(shifts.mean(axis=0)).max() < 4 * s / math.sqrt(n) / math.sqrt(300)
    np.testing.assert_allclose(shifts.std(axis=0), s / math.sqrt(n), rtol=0.15)
    if dims == 2:
        predicted = math.degrees(s * math.sqrt(np.mean(covs)))
        # The closed form: var(angle) = s^2 / sum |q|^2 around the centroid.
        q = reference - centroid
        assert predicted == pytest.approx(math.degrees(s / math.sqrt((q**2).sum())), rel=0.02)
        assert np.std(angles) == pytest.approx(predicted, rel=0.15)


def plain_least_squares_2d(reference, current):
    """Ordinary (non-robust) 2-D Procrustes, written here independently of the module."""
    cx, cy = current.mean(axis=0), reference.mean(axis=0)
    a, b = current - cx, reference - cy
    angle = math.atan2((a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum(), (a * b).sum())
    r = rot2(math.degrees(angle))
    return r, cy - r @ cx


@pytest.mark.parametrize("dims", [2, 3])
def test_anchors_that_moved_by_metres_are_ignored(dims):
    rng = np.random.default_rng(40 + dims)
    sigma, n = 0.02, 50
    s = math.sqrt(2) * sigma
    reference = far_field(rng, n, dims)
    r, t = rigid(dims, 0.5, [0.3, -0.4, 0.1])
    current = (reference - t) @ r + rng.normal(0, s, reference.shape)
    moved = rng.choice(n, size=15, replace=False)  # 30 %
    current[moved] += rng.normal(0, 2.0, (15, dims)) + 1.0
    reg = mv.register(reference, current, sigma)
    assert reg.ok, reg.reason
    assert not reg.inliers[moved].any()
    assert reg.inliers.sum() >= 33
    # The true transform's image of a point 20 m out, against the fitted one.
    probe = np.full(dims, 20.0)
    truth = probe @ r.T + t
    robust_error = np.linalg.norm(reg.apply(probe) - truth)
    assert robust_error < 6 * s / math.sqrt(35)  # a few standard errors of the shift
    if dims == 2:
        r_ls, t_ls = plain_least_squares_2d(reference, current)
        plain_error = np.linalg.norm(probe @ r_ls.T + t_ls - truth)
        assert plain_error > 0.1 > 10 * robust_error


def test_too_few_usable_anchors_refuse_with_the_count():
    rng = np.random.default_rng(7)
    reference = far_field(rng, 8, 2)
    current = reference + 0.1
    current[[0, 1, 2]] = np.nan
    reg = mv.register(reference, current, 0.02)
    assert not reg.ok
    assert reg.code == mv.FEW_ANCHORS
    assert "only 5 usable anchors" in reg.reason and "6 needed" in reg.reason
    assert np.isnan(reg.apply([1.0, 2.0])).all()  # never unregistered numbers


def test_anchors_that_agree_on_no_one_motion_are_refused():
    # 10 anchors, 6 of them thrown metres apart at random: 4 quiet ones are fewer
    # than six and than half.
    rng = np.random.default_rng(8)
    reference = far_field(rng, 10, 2)
    current = reference.copy()
    current[:6] += rng.normal(0, 3.0, (6, 2))
    reg = mv.register(reference, current, 0.02)
    assert not reg.ok and reg.code == mv.FEW_ANCHORS
    assert "of 10 anchors" in reg.reason


def test_a_minority_consensus_is_refused():
    # 30 anchors: 14 quiet, 16 scattered: 14 is enough to fit but not half.
    rng = np.random.default_rng(9)
    reference = far_field(rng, 30, 2)
    current = reference.copy()
    current[:16] += rng.normal(0, 3.0, (16, 2))
    reg = mv.register(reference, current, 0.02)
    assert not reg.ok and reg.code == mv.NO_CONSENSUS, reg.reason
    assert "of 30 anchors agree" in reg.reason


@pytest.mark.parametrize("sigma", [None, 0.0, -1.0, math.nan])
def test_without_an_uncertainty_there_is_no_registration(sigma):
    reference = far_field(np.random.default_rng(1), 20, 2)
    reg = mv.register(reference, reference, sigma)
    assert not reg.ok and reg.code == mv.NO_SIGMA and "uncertainty" in reg.reason


def test_coincident_anchors_are_degenerate():
    reference = np.tile([[40.0, 10.0]], (12, 1))
    reg = mv.register(reference, reference + 0.2, 0.02)
    assert not reg.ok and reg.code == mv.DEGENERATE and "collinear or clustered" in reg.reason


def test_collinear_anchors_in_3d_are_degenerate_and_duplicates_of_two_points_too():
    line = np.c_[np.linspace(-50, 50, 12), np.zeros(12), np.zeros(12)] + [0.0, 30.0, 0.0]
    reg = mv.register(line, line + 0.1, 0.02)
    assert not reg.ok and reg.code == mv.DEGENERATE
    two = np.repeat([[40.0, 0.0, 0.0], [-40.0, 5.0, 1.0]], 6, axis=0)
    assert mv.register(two, two + 0.1, 0.02).code == mv.DEGENERATE


def test_a_tight_cluster_does_not_fix_the_rotation():
    # 20 anchors within 0.2 m: the rotation's standard error s / sqrt(sum q^2) is
    # about 2 degrees, over the half degree accepted.
    rng = np.random.default_rng(4)
    cluster = rng.normal(0, 0.1, (20, 2)) + np.array([40.0, 0.0])
    reg = mv.register(cluster, cluster, 0.02)
    assert not reg.ok and reg.code == mv.DEGENERATE


def test_collinear_anchors_in_2d_still_fix_the_rotation():
    # In the plane a line's direction fixes the angle: accepted, and exact.
    line = np.c_[np.linspace(-50, 50, 12), np.full(12, 30.0)]
    r, t = rigid(2, 0.4, [0.3, 0.1])
    reg = mv.register(line, (line - t) @ r, 0.02)
    assert reg.ok, reg.reason
    np.testing.assert_allclose(reg.rotation, r, atol=1e-12)


def test_duplicates_of_two_distinct_points_in_2d_fix_the_rotation():
    two = np.repeat([[40.0, 0.0], [-40.0, 5.0]], 6, axis=0)
    r, t = rigid(2, -0.3, [0.2, 0.2])
    reg = mv.register(two, (two - t) @ r, 0.02)
    assert reg.ok
    np.testing.assert_allclose(reg.rotation, r, atol=1e-12)


# -- movement statistics --------------------------------------------------------------------


def epoch(rng, dims, sigma, *, frame_deg=0.4, frame_shift=(0.3, -0.2, 0.1), region_motion=None):
    """A reference and a current epoch of 64 far-field anchors and a 42-block ring.

    Both epochs are measured with noise ``sigma``; the current one in a frame turned
    and shifted by the given amounts, after ``region_motion`` moved the ring.
    """
    anchors = far_field(rng, 64, dims)
    region = ring(42, dims)
    moved_region = region if region_motion is None else region_motion(region)
    r, t = rigid(dims, frame_deg, frame_shift)

    def measure(p):
        return p + rng.normal(0, sigma, p.shape)

    ref_a, ref_r = measure(anchors), measure(region)
    cur_a, cur_r = measure((anchors - t) @ r), measure((moved_region - t) @ r)
    return ref_a, cur_a, ref_r, cur_r


@pytest.mark.parametrize("dims", [2, 3])
def test_a_rigid_frame_error_alone_leaves_noise_level_movement(dims):
    rng = np.random.default_rng(60 + dims)
    sigma = 0.02
    ref_a, cur_a, ref_r, cur_r = epoch(rng, dims, sigma)
    reg = mv.register(ref_a, cur_a, sigma)
    got = mv.movement_statistics(ref_r, cur_r, reg, np.zeros(dims), sigma)
    assert got.usable and got.values["move_unusable"] == 0
    assert got.values["move_max_z"] < mv.max_z_threshold(42, dims)
    assert got.values["move_max"] < 6 * math.sqrt(2) * sigma
    assert abs(got.values["move_convergence_z"]) < CONVERGENCE_Z
    # Unregistered, the frame error of decimetres would be the largest "movement".
    raw = np.linalg.norm(cur_r - ref_r, axis=1).max()
    assert raw > 0.25 > 2 * got.values["move_max"]
    assert set(got.values) == set(mv.movement_keys(dims))
    assert got.values["reg_anchors"] == reg.n_anchors
    assert abs(got.values["reg_rotation_deg"]) == pytest.approx(0.4, abs=0.05)


@pytest.mark.parametrize("dims", [2, 3])
def test_reported_shift_is_the_frames_at_the_opening_centre(dims):
    rng = np.random.default_rng(65)
    ref_a, cur_a, ref_r, cur_r = epoch(rng, dims, 1e-6, frame_deg=0.0)
    reg = mv.register(ref_a, cur_a, 1e-6)
    got = mv.movement_statistics(ref_r, cur_r, reg, np.zeros(dims), 1e-6).values
    # The epoch's survey put every point 0.3, -0.2, 0.1 m short of where the reference
    # has it; registering adds that back.
    expected = np.array([0.3, -0.2, 0.1])[:dims]
    shifts = [got[f"reg_shift_{a}"] for a in "xyz"[:dims]]
    np.testing.assert_allclose(shifts, expected, atol=1e-5)


@pytest.mark.parametrize("dims", [2, 3])
def test_a_uniform_convergence_of_c_metres_reads_c(dims):
    rng = np.random.default_rng(70 + dims)
    sigma, c = 0.02, 0.05

    def converge(region):
        inward = -region / np.linalg.norm(region, axis=1, keepdims=True)
        return region + c * inward

    ref_a, cur_a, ref_r, cur_r = epoch(rng, dims, sigma, region_motion=converge)
    reg = mv.register(ref_a, cur_a, sigma)
    got = mv.movement_statistics(ref_r, cur_r, reg, np.zeros(dims), sigma).values
    noise = math.sqrt(2) * sigma / math.sqrt(42)
    assert got["move_convergence"] == pytest.approx(c, abs=4 * noise)
    # 0.05 m in 42 blocks of 0.028 m noise: far past the 4-sigma bound.
    assert got["move_convergence_z"] > 2 * CONVERGENCE_Z  # expected 11.5
    # Noise-free, the convergence is c exactly and every block moved by c.
    ref_a, cur_a, ref_r, cur_r = epoch(rng, dims, 0.0, region_motion=converge)
    exact = mv.movement_statistics(
        ref_r, cur_r, mv.register(ref_a, cur_a, 1e-6), np.zeros(dims), 1e-6
    )
    assert exact.values["move_convergence"] == pytest.approx(c, abs=1e-9)
    assert exact.values["move_max"] == pytest.approx(c, abs=1e-9)


@pytest.mark.parametrize("dims", [2, 3])
def test_noise_alone_exceeds_the_thresholds_at_their_stated_rate(dims):
    # 2000 noise-only epochs, each registered on its own noisy anchors. For the
    # p = 0.05 thresholds the exceedance rate is binomial, sd 0.005; 4 of them is the
    # tolerance (the shared registration error makes blocks slightly dependent, which
    # can only lower the max's rate, so the bound on that side is one-sided).
    rng = np.random.default_rng(80 + dims)
    sigma, n, p = 0.02, 2000, 0.05
    anchors, region = far_field(rng, 64, dims), ring(42, dims)
    maxz, conv = np.empty(n), np.empty(n)
    for i in range(n):
        ref_a = anchors + rng.normal(0, sigma, anchors.shape)
        cur_a = anchors + rng.normal(0, sigma, anchors.shape) + 0.3  # and a frame shift
        ref_r = region + rng.normal(0, sigma, region.shape)
        cur_r = region + rng.normal(0, sigma, region.shape) + 0.3
        reg = mv.register(ref_a, cur_a, sigma)
        values = mv.movement_statistics(ref_r, cur_r, reg, np.zeros(dims), sigma).values
        maxz[i], conv[i] = values["move_max_z"], values["move_convergence_z"]
    tol = 4 * math.sqrt(p * (1 - p) / n)
    rate = float((maxz > mv.max_z_threshold(42, dims, p)).mean())
    assert p - tol < rate < p + tol
    # move_convergence_z is N(0, 1): its two-sided 5 % point is 1.96.
    assert abs(float((np.abs(conv) > 1.959964).mean()) - p) < tol
    assert abs(conv.mean()) < 4 / math.sqrt(n)
    assert conv.std() == pytest.approx(1.0, abs=0.06)


def test_undetected_blocks_are_left_out():
    rng = np.random.default_rng(90)
    sigma = 0.02
    ref_a, cur_a, ref_r, cur_r = epoch(rng, 2, sigma)
    ref_r[3] = np.nan
    cur_r[[5, 6]] = np.nan
    cur_r[7] += 5.0  # would dominate move_max...
    cur_r[8, 0] = np.nan  # ...as this half-NaN row must not
    reg = mv.register(ref_a, cur_a, sigma)
    got = mv.movement_statistics(ref_r, cur_r, reg, np.zeros(2), sigma).values
    assert got["move_blocks"] == 42 - 4
    assert math.isfinite(got["move_max"]) and got["move_max"] > 4.5


def test_fewer_than_three_region_blocks_are_unusable_with_the_reason():
    rng = np.random.default_rng(91)
    ref_a, cur_a, ref_r, cur_r = epoch(rng, 2, 0.02)
    cur_r[2:] = np.nan
    reg = mv.register(ref_a, cur_a, 0.02)
    got = mv.movement_statistics(ref_r, cur_r, reg, np.zeros(2), 0.02)
    assert not got.usable and "only 2 region blocks" in got.reason
    assert got.values["move_unusable"] == mv.FEW_BLOCKS
    assert all(math.isnan(got.values[k]) for k in ("move_max", "move_max_z", "move_convergence_z"))
    # The registration itself was fine: what it did is still reported.
    assert math.isfinite(got.values["reg_shift_x"])
    assert "fewer than 3 region blocks" in describe_unusable(got.values)
    assert "(2 detected)" in describe_unusable(got.values)


@pytest.mark.parametrize("sigma", [None, 0.0, math.nan])
def test_no_uncertainty_means_no_movement_statistics(sigma):
    rng = np.random.default_rng(92)
    ref_a, cur_a, ref_r, cur_r = epoch(rng, 2, 0.02)
    reg = mv.register(ref_a, cur_a, 0.02)
    got = mv.movement_statistics(ref_r, cur_r + 3.0, reg, np.zeros(2), sigma)
    assert not got.usable and got.values["move_unusable"] == mv.NO_SIGMA
    assert math.isnan(got.values["move_max_z"]) and math.isnan(got.values["move_max"])


def test_a_refused_registration_gives_nan_statistics_and_its_reason():
    rng = np.random.default_rng(93)
    ref_a, cur_a, ref_r, cur_r = epoch(rng, 2, 0.02)
    reg = mv.register(ref_a[:4], cur_a[:4], 0.02)
    got = mv.movement_statistics(ref_r, cur_r + 3.0, reg, np.zeros(2), 0.02)
    assert not got.usable and "only 4 usable anchors" in got.reason
    assert got.values["move_unusable"] == mv.FEW_ANCHORS
    assert all(math.isnan(v) for k, v in got.values.items() if k.startswith(("move_max", "reg_s")))
    assert "too few far-field anchors" in describe_unusable(got.values)


def test_describe_unusable_of_usable_and_of_absent_values():
    assert describe_unusable({"move_unusable": 0.0}) == ""
    assert describe_unusable({}) == "no movement statistics stored"
