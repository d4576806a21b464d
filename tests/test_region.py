"""Region of interest: chosen once by distance to the opening, followed by block id."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gprwarn.topology import barcodes, features, region_cloud, select_region


def mosaic(seed: int = 0, opening_radius: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """A jittered 5 m block mosaic around a round opening, with shuffled, sparse block ids."""
    rng = np.random.default_rng(seed)
    axis = np.arange(-40.0, 41.0, 5.0)
    gx, gy = np.meshgrid(axis, axis)
    blocks = np.c_[gx.ravel(), gy.ravel()] + rng.uniform(-0.5, 0.5, (axis.size**2, 2))
    blocks = blocks[np.hypot(*blocks.T) > opening_radius]
    ids = rng.permutation(len(blocks)) * 7 + 1000
    return blocks, ids


def test_nearest_first_against_brute_force() -> None:
    blocks, ids = mosaic()
    centre = np.array([1.5, -2.0])
    got = select_region(blocks, ids, centre, k=42)
    distance = {int(b): float(np.hypot(*(p - centre))) for p, b in zip(blocks, ids, strict=True)}
    expected = sorted(distance, key=lambda b: (distance[b], b))[:42]
    assert got.tolist() == expected
    assert got.dtype == np.int64


def test_ring_around_the_opening_makes_the_tunnel_the_longest_bar() -> None:
    blocks, ids = mosaic(seed=1)
    region = select_region(blocks, ids, np.zeros(2), k=42)
    cloud, missing = region_cloud(blocks, ids, region)
    assert missing == 0
    # Blocks all around the opening: no angular gap wider than a block or two.
    angles = np.sort(np.arctan2(cloud[:, 1], cloud[:, 0]))
    gaps = np.diff(np.r_[angles, angles[0] + 2 * np.pi])
    assert gaps.max() < np.pi / 6
    h0, h1 = barcodes(cloud)
    got = features([h0, h1])
    # A cycle around the opening's centre dies only when a Rips triangle covers the centre
    # (mod-2 winding number of its shadow), and a triangle with every corner at least rho
    # away from a point it covers has a side of at least sqrt(3) rho.
    rho = np.hypot(*cloud.T).min()
    death = got["h1_longest_birth"] + got["h1_longest_length"]
    assert death >= np.sqrt(3) * rho * (1 - 1e-6)
    # It is born once neighbouring blocks link up, and it is the one long bar.
    assert got["h1_longest_birth"] < 1.5 * got["spacing"]
    assert np.sum(h1[:, 1] - h1[:, 0] > got["long_threshold"]) == 1


def test_centre_defaults_to_the_centroid_of_detected_blocks() -> None:
    blocks, ids = mosaic(seed=2)
    blocks = blocks + np.array([3e5, 6e6])  # a site frame far from the origin
    blocks[ids % 3 == 0] = np.nan
    detected = np.isfinite(blocks).all(axis=1)
    centroid = blocks[detected].mean(axis=0)
    got = select_region(blocks, ids, None, k=30)
    assert got.tolist() == select_region(blocks, ids, centroid, k=30).tolist()


def test_undetected_blocks_are_never_chosen() -> None:
    blocks, ids = mosaic(seed=3)
    nearest = select_region(blocks, ids, np.zeros(2), k=10)
    blocks[np.isin(ids, nearest[:4])] = np.nan
    got = select_region(blocks, ids, np.zeros(2), k=10)
    assert not np.isin(got, nearest[:4]).any()
    assert got[:6].tolist() == nearest[4:].tolist()


def test_fewer_detected_than_k_returns_them_all() -> None:
    blocks = np.array([[0.0, 0.0], [1.0, 0.0], [np.nan, np.nan]])
    assert select_region(blocks, np.array([5, 6, 7]), k=42).tolist() == [5, 6]


def test_ties_go_to_the_smaller_id() -> None:
    blocks = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    assert select_region(blocks, np.array([40, 10, 30, 20]), np.zeros(2), k=4).tolist() == [
        10,
        20,
        30,
        40,
    ]


def test_region_is_followed_by_id_and_missing_blocks_are_counted_not_replaced() -> None:
    blocks, ids = mosaic(seed=4)
    region = select_region(blocks, ids, np.zeros(2), k=42)
    later = blocks + 0.1
    later[ids == region[0]] = np.nan  # not detected in this epoch
    keep = ids != region[1]  # not in this epoch's file at all
    order = np.random.default_rng(0).permutation(keep.sum())
    cloud, missing = region_cloud(later[keep][order], ids[keep][order], region)
    assert missing == 2
    expected = np.array([later[ids == b][0] for b in region[2:]])
    np.testing.assert_array_equal(cloud, expected)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 60), drop=st.integers(0, 20))
def test_region_cloud_accounts_for_every_region_block(seed: int, k: int, drop: int) -> None:
    rng = np.random.default_rng(seed)
    blocks, ids = mosaic(seed=seed % 7)
    region = select_region(blocks, ids, rng.normal(0, 5, 2), k=k)
    blocks = blocks.copy()
    blocks[rng.choice(len(blocks), size=drop, replace=False)] = np.nan
    cloud, missing = region_cloud(blocks, ids, region)
    detected = np.isfinite(blocks[np.isin(ids, region)]).all(axis=1).sum()
    assert len(cloud) == detected and missing == len(region) - detected
    assert np.isfinite(cloud).all()


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: select_region(np.zeros((3, 2)), np.arange(2)), "block_ids"),
        (lambda: select_region(np.zeros(3), np.arange(3)), "positions"),
        (lambda: select_region(np.zeros((3, 2)), np.arange(3), k=0), "k must"),
        (lambda: select_region(np.zeros((3, 2)), np.arange(3), [0.0, np.nan]), "center"),
        (lambda: select_region(np.zeros((3, 2)), np.arange(3), [0.0, 0.0, 0.0]), "center"),
        (lambda: select_region(np.zeros((3, 2)), np.array([0.5, 1, 2])), "integers"),
        (lambda: region_cloud(np.zeros((3, 2)), np.array([1, 1, 2]), [1]), "unique"),
    ],
)
def test_bad_input_is_refused(call, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        call()


# ---------------------------------------------------------------- untracked (issue 20)


def test_nearest_blocks_against_brute_force() -> None:
    from gprwarn.topology import nearest_blocks

    blocks, _ = mosaic(seed=3)
    blocks[::9] = np.nan  # empty slots are never chosen
    centre = np.array([0.7, 1.1])
    got = nearest_blocks(blocks, centre, k=42)
    detected = [p for p in blocks if np.isfinite(p).all()]
    expected = sorted(detected, key=lambda p: float(np.hypot(*(p - centre))))[:42]
    assert np.array_equal(got, np.array(expected))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 60))
def test_nearest_blocks_do_not_depend_on_the_slots(seed: int, k: int) -> None:
    from gprwarn.topology import nearest_blocks

    blocks, _ = mosaic(seed=seed % 7)
    rng = np.random.default_rng(seed)
    blocks[rng.random(len(blocks)) < 0.1] = np.nan
    # Exact ties in distance too: a mirrored pair of blocks sits at one radius.
    blocks[0], blocks[1] = [12.0, 3.0], [-12.0, 3.0]
    centre = np.array([0.0, 3.0])
    shuffled = blocks[rng.permutation(len(blocks))]
    assert np.array_equal(nearest_blocks(blocks, centre, k), nearest_blocks(shuffled, centre, k))
