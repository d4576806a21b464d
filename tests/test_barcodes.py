"""Exact sparse Rips barcodes against dense ripser, closed forms and invariances."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from ripser import ripser
from scipy.sparse.csgraph import minimum_spanning_tree
from scipy.spatial.distance import cdist, pdist, squareform

from gprwarn.topology import barcodes, rips_threshold


@pytest.fixture(autouse=True, params=["dense-small", "sparse"])
def path(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Run every test through both code paths: small clouds go dense unless forced sparse."""
    if request.param == "sparse":
        module = importlib.import_module("gprwarn.topology.barcodes")
        monkeypatch.setattr(module, "DENSE_MAX", 0)
    return request.param


# ripser rounds every distance to float32 (relative spacing 2**-23 ~ 1.2e-7).
FLOAT32_RTOL = 1e-6


def jittered_grid(n: int, seed: int, spacing: float = 5.0, hole: float = 10.0) -> np.ndarray:
    """About ``n`` blocks of a jittered lattice around a round opening of radius ``hole``."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n + np.pi * (hole / spacing) ** 2))) + 2
    axis = (np.arange(side) - side / 2) * spacing
    gx, gy = np.meshgrid(axis, axis)
    grid = np.c_[gx.ravel(), gy.ravel()]
    grid = grid[np.hypot(grid[:, 0], grid[:, 1]) > hole]
    grid = grid[np.argsort(np.hypot(grid[:, 0], grid[:, 1]), kind="stable")][:n]
    return grid + rng.uniform(-0.5, 0.5, grid.shape) * spacing * 0.2


def sorted_rows(dgm: np.ndarray) -> np.ndarray:
    dgm = np.asarray(dgm, dtype=np.float64).reshape(-1, 2)
    return dgm[np.lexsort((dgm[:, 1], dgm[:, 0]))]


def assert_same(a: np.ndarray, b: np.ndarray, rtol: float = FLOAT32_RTOL) -> None:
    a, b = sorted_rows(a), sorted_rows(b)
    assert a.shape == b.shape, f"{a.shape} bars != {b.shape} bars"
    scale = max(1.0, float(np.abs(a[np.isfinite(a)]).max(initial=0.0)))
    np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * scale)


def dense_reference(points: np.ndarray) -> list[np.ndarray]:
    """Dense ripser on float64 distances of the centred cloud: the full filtration."""
    centred = points - points.mean(axis=0)
    return ripser(squareform(pdist(centred)), distance_matrix=True, maxdim=1)["dgms"]


def significant(dgm: np.ndarray, scale: float) -> np.ndarray:
    """Bars longer than float32 noise: whether a shorter one survives is rounding luck."""
    dgm = sorted_rows(dgm)
    return dgm[dgm[:, 1] - dgm[:, 0] > 1e-5 * scale]


# ---------------------------------------------------------------- against dense ripser


@pytest.mark.parametrize(
    ("kind", "n", "seed"),
    [
        ("uniform", 30, 0),
        ("uniform", 150, 1),
        ("uniform", 500, 2),
        ("grid", 42, 3),
        ("grid", 200, 4),
        ("grid", 500, 5),
        ("clusters", 300, 6),
    ],
)
def test_matches_dense_ripser(kind: str, n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    if kind == "uniform":
        points = rng.uniform(0, 50, (n, 2))
    elif kind == "grid":
        points = jittered_grid(n, seed)
    else:
        centres = rng.uniform(0, 200, (5, 2))
        points = centres[rng.integers(0, 5, n)] + rng.normal(0, 3, (n, 2))
    ours = barcodes(points)
    reference = dense_reference(points)
    assert_same(ours[0], reference[0])
    assert_same(ours[1], reference[1])
    assert not np.isinf(ours[1]).any(), "every H1 class of a full Rips filtration dies"


def test_matches_dense_ripser_in_3d() -> None:
    points = np.random.default_rng(7).uniform(0, 10, (120, 3))
    ours = barcodes(points)
    reference = dense_reference(points)
    assert_same(ours[0], reference[0])
    assert_same(ours[1], reference[1])


def test_rips_threshold_is_the_longest_rng_edge_outside_the_emst_by_brute_force() -> None:
    points = np.random.default_rng(8).uniform(0, 10, (90, 2))
    dist = squareform(pdist(points))
    tree = minimum_spanning_tree(dist).tocoo()
    in_tree = {(min(a, b), max(a, b)) for a, b in zip(tree.row, tree.col, strict=True)}
    longest = 0.0
    for u in range(len(points)):
        for v in range(u + 1, len(points)):
            r = dist[u, v]
            in_lune = (dist[u] < r) & (dist[v] < r)
            if not in_lune.any() and (u, v) not in in_tree:
                longest = max(longest, r)
    assert rips_threshold(points) == pytest.approx(longest, rel=1e-12)
    births = barcodes(points)[1][:, 0]
    assert births.max() <= longest * (1 + FLOAT32_RTOL)


def test_a_far_outlier_does_not_push_the_threshold_out() -> None:
    points = jittered_grid(300, seed=16)
    with_outlier = np.r_[points, [[5e4, 0.0]]]
    # The outlier joins the cloud by an EMST edge only, so no class is born out there.
    assert rips_threshold(with_outlier) == pytest.approx(rips_threshold(points))
    h0, h1 = barcodes(with_outlier)
    assert_same(h1, barcodes(points)[1])
    assert np.sort(h0[:, 1])[-2] == pytest.approx(cdist(points, [[5e4, 0.0]]).min())


# ---------------------------------------------------------------- closed forms


@pytest.mark.parametrize("n", [4, 5, 6, 7, 9, 12, 13, 40])
def test_evenly_spaced_circle(n: int) -> None:
    # Adamaszek (2013): VR of n evenly spaced circle points, edges up to k steps, is a
    # circle while k/n < 1/3 and has no H1 from k = ceil(n/3) on.
    radius = 10.0
    angle = 2 * np.pi * np.arange(n) / n
    points = radius * np.c_[np.cos(angle), np.sin(angle)]
    h0, h1 = barcodes(points)
    side = 2 * radius * np.sin(np.pi / n)
    death = 2 * radius * np.sin(np.pi * np.ceil(n / 3) / n)
    assert h1.shape == (1, 2)
    np.testing.assert_allclose(h1[0], [side, death], rtol=FLOAT32_RTOL)
    np.testing.assert_allclose(np.sort(h0[:, 1])[:-1], side, rtol=1e-12)
    assert np.isinf(h0[:, 1]).sum() == 1


def test_square_lattice() -> None:
    rows, cols, h = 4, 6, 2.5
    points = h * np.array([(i, j) for i in range(rows) for j in range(cols)], dtype=float)
    h0, h1 = barcodes(points)
    np.testing.assert_allclose(np.sort(h0[:, 1])[:-1], h, rtol=1e-12)
    assert len(h0) == rows * cols
    # Each cell is a hole from its side to its diagonal.
    assert h1.shape == ((rows - 1) * (cols - 1), 2)
    np.testing.assert_allclose(h1, np.tile([h, h * np.sqrt(2)], (len(h1), 1)), rtol=FLOAT32_RTOL)


def test_two_far_clusters() -> None:
    gap = 10.0
    cell = np.array([(i, j) for i in range(3) for j in range(3)], dtype=float)
    points = np.r_[cell, cell + np.array([2 + gap, 0.0])]
    h0, h1 = barcodes(points)
    deaths = np.sort(h0[:, 1])
    np.testing.assert_allclose(deaths[:16], 1.0, rtol=1e-12)
    assert deaths[16] == pytest.approx(gap, rel=1e-12)
    assert cdist(cell, cell + np.array([2 + gap, 0.0])).min() == pytest.approx(gap)
    assert np.isinf(deaths[17])
    # Four cells per cluster, and the two rectangles closed by the parallel gap edges.
    expected = [[1.0, np.sqrt(2)]] * 8 + [[gap, np.hypot(gap, 1.0)]] * 2
    assert_same(h1, np.array(expected))


# ---------------------------------------------------------------- degenerate clouds


def test_duplicate_blocks_give_zero_length_h0_bars() -> None:
    points = jittered_grid(80, seed=9)
    doubled = np.r_[points, points[:5], points[:1]]
    h0, h1 = barcodes(doubled)
    assert len(h0) == len(doubled)
    assert np.sum(h0[:, 1] == 0.0) == 6
    unique_h0, unique_h1 = barcodes(points)
    assert_same(h0[h0[:, 1] > 0], unique_h0)
    assert_same(h1, unique_h1)
    assert_same(h1, dense_reference(points)[1])


@pytest.mark.parametrize("dims", [2, 3])
def test_collinear_cloud(dims: int) -> None:
    rng = np.random.default_rng(10)
    t = np.sort(rng.uniform(0, 100, 50))
    direction = rng.normal(size=dims)
    direction /= np.linalg.norm(direction)
    points = 3.0 + t[:, None] * direction
    h0, h1 = barcodes(points)
    np.testing.assert_allclose(np.sort(h0[:, 1])[:-1], np.sort(np.diff(t)), rtol=1e-9)
    assert h1.shape == (0, 2)
    assert_same(h1, dense_reference(points)[1])


def test_coplanar_cloud_in_3d() -> None:
    rng = np.random.default_rng(11)
    flat = jittered_grid(60, seed=11)
    basis = np.linalg.qr(rng.normal(size=(3, 3)))[0][:, :2]
    points = flat @ basis.T + [1.0, -2.0, 5.0]
    ours = barcodes(points)
    assert_same(ours[0], barcodes(flat)[0], rtol=1e-9)
    assert_same(ours[1], dense_reference(points)[1])


@pytest.mark.parametrize(
    ("points", "h0_deaths", "n_h1"),
    [
        (np.empty((0, 2)), [], 0),
        (np.array([[1.0, 2.0]]), [np.inf], 0),
        (np.array([[0.0, 0.0], [3.0, 4.0]]), [5.0, np.inf], 0),
        (np.array([[0.0, 0.0], [0.0, 0.0]]), [0.0, np.inf], 0),
        (np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), [1.0, 1.0, np.inf], 0),
        (np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]), [1.0, 1.0, np.inf], 0),
        (np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]), [1.0] * 3 + [np.inf], 1),
    ],
)
def test_tiny_clouds(points: np.ndarray, h0_deaths: list[float], n_h1: int) -> None:
    h0, h1 = barcodes(points)
    np.testing.assert_allclose(np.sort(h0[:, 1]), h0_deaths)
    assert h0.dtype == np.float64 and h0.shape == (len(points), 2)
    assert h1.shape == (n_h1, 2)


def test_maxdim_zero_returns_only_h0() -> None:
    dgms = barcodes(jittered_grid(30, seed=12), maxdim=0)
    assert len(dgms) == 1 and len(dgms[0]) == 30


@pytest.mark.parametrize(
    ("points", "message"),
    [
        (np.array([[0.0, 1.0], [np.nan, 2.0]]), "row 1"),
        (np.array([[0.0, np.inf]]), "finite"),
        (np.zeros(5), "shape"),
    ],
)
def test_bad_points_are_refused(points: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        barcodes(points)


def test_maxdim_two_is_refused() -> None:
    with pytest.raises(ValueError, match="maxdim"):
        barcodes(np.zeros((3, 2)), maxdim=2)


# ---------------------------------------------------------------- numerics and invariances


def test_offset_by_a_million_metres() -> None:
    points = jittered_grid(300, seed=13)
    near, far = barcodes(points), barcodes(points + np.array([1e6, -1e6]))
    for a, b in zip(near, far, strict=True):
        assert_same(a, b)


@pytest.mark.parametrize("scale", [1e-6, 1e6])
def test_tiny_and_huge_scales(scale: float) -> None:
    points = jittered_grid(200, seed=14)
    unit, scaled = barcodes(points), barcodes(points * scale)
    for a, b in zip(unit, scaled, strict=True):
        assert_same(a * scale, b)


def test_float32_input() -> None:
    points = jittered_grid(200, seed=15).astype(np.float32)
    ours = barcodes(points)
    reference = dense_reference(points.astype(np.float64))
    assert ours[0].dtype == np.float64
    assert_same(ours[0], reference[0])
    assert_same(ours[1], reference[1])


clouds = st.builds(
    lambda seed, n: np.random.default_rng(seed).uniform(-20, 20, (n, 2)),
    st.integers(0, 2**32 - 1),
    st.integers(4, 60),
)


@settings(max_examples=25, deadline=None)
@given(points=clouds, seed=st.integers(0, 2**32 - 1))
def test_permutation_invariance(points: np.ndarray, seed: int) -> None:
    shuffled = points[np.random.default_rng(seed).permutation(len(points))]
    for a, b in zip(barcodes(points), barcodes(shuffled), strict=True):
        assert_same(a, b)


@settings(max_examples=25, deadline=None)
@given(
    points=clouds,
    angle=st.floats(0, 2 * np.pi),
    shift=st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6)),
    mirror=st.booleans(),
)
def test_rigid_motion_invariance(
    points: np.ndarray, angle: float, shift: tuple[float, float], mirror: bool
) -> None:
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    if mirror:
        rotation = rotation @ np.diag([1.0, -1.0])
    moved = points @ rotation.T + np.asarray(shift)
    a0, a1 = barcodes(points)
    b0, b1 = barcodes(moved)
    # 1e6 m shifts cost coordinates ~1e-10 m; rounding can flip float32-noise-length bars.
    assert_same(a0, b0, rtol=1e-6)
    assert_same(significant(a1, 40.0), significant(b1, 40.0), rtol=1e-5)


def test_threshold_raising_alone_reaches_the_full_answer(monkeypatch: pytest.MonkeyPatch) -> None:
    # Without the hole guess the first cut is t_birth, far below the opening's death:
    # the stopping rule alone must raise the cut until no H1 class is alive.
    module = importlib.import_module("gprwarn.topology.barcodes")
    monkeypatch.setattr(module, "_hole_guess", lambda graph, t: 0.0)
    points = jittered_grid(400, seed=17)
    assert rips_threshold(points) < 8.0
    ours = barcodes(points)
    reference = dense_reference(points)
    assert_same(ours[1], reference[1])
    assert ours[1][:, 1].max() > 15.0  # the opening's bar, found only after raising


def test_two_stray_blocks_far_out_are_exact_or_a_clear_error() -> None:
    # Two stray blocks 2 km out and 1 km apart, each nearest its own corner of the
    # cloud: both bridging edges are RNG edges and only one is an EMST edge, so a real
    # H1 class is born 2 km out and the exact cut has to reach it.
    points = np.r_[jittered_grid(150, seed=18), [[2000.0, -500.0], [2000.0, 500.0]]]
    ours = barcodes(points)
    assert_same(ours[1], dense_reference(points)[1])
    assert ours[1][:, 0].max() > 1900.0
    with pytest.raises(ValueError, match=r"over the budget of 1000 \(H1 classes are born"):
        barcodes(points, max_edges=1000)


def test_a_large_hole_over_the_edge_budget_is_a_clear_error() -> None:
    points = jittered_grid(2000, seed=19, hole=60.0)
    with pytest.raises(ValueError, match=r"over the budget of 20000 \(a hole some"):
        barcodes(points, max_edges=20_000)
