"""Diagram distances: analytic cases, metric properties, and persim as the reference."""

from __future__ import annotations

import math
import warnings

import matplotlib
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gprwarn.feature_names import DISTANCE_NAMES
from gprwarn.topology import barcodes
from gprwarn.topology.distances import bottleneck, diagram_distances, wasserstein

# persim 0.3's landscapes module switches matplotlib's text.usetex on at import: kept
# from the rest of the session, whose charts would need LaTeX (gprwarn's own drawing
# ignores the setting; tests/test_report.py).
with matplotlib.rc_context():
    persim = pytest.importorskip("persim", reason="the reference: pip install 'gprwarn[test]'")


def _diagram(draw: st.DrawFn, size: int) -> np.ndarray:
    births = draw(st.lists(st.integers(0, 20), min_size=size, max_size=size))
    lengths = draw(st.lists(st.integers(0, 20), min_size=size, max_size=size))
    # Points on a 0.25 m grid: ties and zero-length bars, the cases a bisection can miss.
    b = np.asarray(births, dtype=float) * 0.25
    return np.c_[b, b + np.asarray(lengths, dtype=float) * 0.25]


@st.composite
def diagram_pairs(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray]:
    m, n = draw(st.integers(1, 12)), draw(st.integers(1, 12))
    return _diagram(draw, m), _diagram(draw, n)


@st.composite
def diagram_triples(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return tuple(_diagram(draw, draw(st.integers(0, 8))) for _ in range(3))  # type: ignore[return-value]


@settings(max_examples=200, deadline=None)
@given(diagram_pairs())
def test_both_distances_equal_persim_s(pair):
    a, b = pair
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert bottleneck(a, b) == pytest.approx(persim.bottleneck(a, b), abs=1e-12)
        assert wasserstein(a, b) == pytest.approx(persim.wasserstein(a, b), abs=1e-9)


def test_duplicates_and_diagonal_points_by_hand_and_against_persim():
    # Hypothesis finds on persim 0.3.0-0.3.3 (the reason for pyproject's 0.3.4 floor).
    # Zero-length bars alone: nothing to move, both distances 0 (0.3.3 raised IndexError).
    a = b = np.array([[0.0, 0.0]])
    assert bottleneck(a, b) == wasserstein(a, b) == 0.0
    assert persim.bottleneck(a, b) == persim.wasserstein(a, b) == 0.0
    # Two bars (0, 4.75) against one (0, 2.5): one of them goes to the diagonal, 4.75 / 2.
    a, b = (
        np.array([[0, 2.5]]),
        np.array([[0.25, 0.25], [0, 4.75], [0.25, 0.25], [0, 0.25], [0, 4.75]]),
    )
    assert bottleneck(a, b) == 2.375 == pytest.approx(persim.bottleneck(a, b), abs=1e-12)
    # 1-Wasserstein, Euclidean ground metric: (0, 0.25) matches itself, the zero-length
    # bars cost nothing, (0, 0.5) goes to the diagonal, 0.5 / sqrt(2) away (matching it to
    # (0, 0.25) instead costs 0.25 + 0.25 / sqrt(2)). persim 0.3.0 said 0.25.
    a, b = np.array([[0, 0.25]]), np.array([[0, 0], [0, 0], [0, 0.25], [0, 0.5]])
    expected = 0.5 / math.sqrt(2)
    assert wasserstein(a, b) == pytest.approx(expected, abs=1e-12)
    assert persim.wasserstein(a, b) == pytest.approx(expected, abs=1e-9)


@settings(max_examples=100, deadline=None)
@given(diagram_triples())
def test_they_are_metrics_symmetric_and_with_the_triangle_inequality(triple):
    a, b, c = triple
    for distance in (bottleneck, wasserstein):
        assert distance(a, a) == 0.0
        assert distance(a, b) == pytest.approx(distance(b, a), abs=1e-12)
        assert distance(a, c) <= distance(a, b) + distance(b, c) + 1e-9


def test_one_point_against_an_empty_diagram_is_its_distance_to_the_diagonal():
    point = np.array([[1.0, 4.0]])
    empty = np.empty((0, 2))
    assert bottleneck(point, empty) == 1.5
    assert wasserstein(point, empty) == pytest.approx(3.0 / math.sqrt(2))
    assert bottleneck(empty, empty) == wasserstein(empty, empty) == 0.0


def test_a_diagram_shifted_a_little_is_as_far_as_the_shift():
    rng = np.random.default_rng(3)
    births = rng.uniform(0, 1, 10)
    a = np.c_[births, births + rng.uniform(2, 3, 10)]  # long bars: matched to their shifts
    shift = np.array([0.01, -0.02])
    assert bottleneck(a, a + shift) == pytest.approx(0.02)
    assert wasserstein(a, a + shift) == pytest.approx(10 * math.hypot(*shift))


def test_the_essential_class_is_left_out():
    a = np.array([[0.0, np.inf], [0.0, 1.0]])
    b = np.array([[0.0, np.inf], [0.0, 1.0]])
    assert bottleneck(a, b) == 0.0 and wasserstein(a, b) == 0.0


def test_a_ring_that_closes_in_moves_away_from_its_reference():
    angles = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    ring = np.c_[np.cos(angles), np.sin(angles)] * 10.0
    # The crown sags: the top of the ring moves down by 2 m, a ring 20 % smaller in height.
    sagged = ring.copy()
    sagged[:, 1] = np.where(sagged[:, 1] > 0, sagged[:, 1] * 0.8, sagged[:, 1])
    reference = barcodes(ring, maxdim=1)[:2]
    same = diagram_distances(barcodes(ring + 1e6, maxdim=1)[:2], reference)
    moved = diagram_distances(barcodes(sagged, maxdim=1)[:2], reference)
    assert list(same) == list(moved) == list(DISTANCE_NAMES)
    assert max(same.values()) < 1e-6  # rigid motion, a 1e6 m offset included, changes nothing
    assert moved["h1_bottleneck_reference"] > 0.5
