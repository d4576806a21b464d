"""The fourteen Table 1 features: hand-computed diagrams, conventions, scale awareness."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gprwarn.topology import (
    EXTRA_NAMES,
    FEATURE_NAMES,
    barcodes,
    features,
    region_cloud,
    select_region,
    spacing,
)

INF = np.inf
H0 = np.array([[0, 1], [0, 2], [0, 0], [0, 3], [0, INF]], dtype=float)
H1 = np.array([[1, 3], [2, 2.5], [1.5, 10], [4, 4.2]], dtype=float)

#: counts and thresholds are not lengths; everything else scales with the cloud
LENGTH_FEATURES = [n for n in FEATURE_NAMES if not n.endswith("_count")]


def test_keys_are_table_1_in_order_then_extras() -> None:
    assert FEATURE_NAMES == (
        "h0_length_sum",
        "h1_length_sum",
        "h0_second_longest",
        "h0_third_longest",
        "h0_finite_length_sum",
        "h0_finite_length_mean",
        "h1_longest_birth",
        "h1_longest_length",
        "h1_min_birth_long",
        "h1_mean_midpoint_long",
        "h1_length_sum_over_filter",
        "h1_length_mean_over_filter",
        "h0_count",
        "h1_count",
    )
    assert tuple(features([H0, H1])) == FEATURE_NAMES + EXTRA_NAMES


def test_hand_computed_with_explicit_thresholds() -> None:
    got = features([H0, H1], long_threshold=1.0, filter_value=0.4)
    # filtration_max = largest finite death = 10, so the infinite H0 bar has length 10.
    expected = {
        "h0_length_sum": 1 + 2 + 0 + 3 + 10,
        "h1_length_sum": 2 + 0.5 + 8.5 + 0.2,
        "h0_second_longest": 3,
        "h0_third_longest": 2,
        "h0_finite_length_sum": 6,
        "h0_finite_length_mean": 1.5,
        "h1_longest_birth": 1.5,
        "h1_longest_length": 8.5,
        "h1_min_birth_long": 1.0,
        "h1_mean_midpoint_long": (2 + 5.75) / 2,
        "h1_length_sum_over_filter": 11.0,
        "h1_length_mean_over_filter": 11.0 / 3,
        "h0_count": 5,
        "h1_count": 4,
        "spacing": 2.0,
        "long_threshold": 1.0,
        "filter_value": 0.4,
        "filtration_max": 10.0,
    }
    assert got == pytest.approx(expected, rel=1e-12)


def test_default_thresholds_are_multiples_of_the_spacing() -> None:
    got = features([H0, H1])
    assert spacing(H0) == 2.0  # median of the positive finite H0 lengths 1, 2, 3
    assert got["long_threshold"] == 3.0 and got["filter_value"] == 1.0
    assert got["h1_min_birth_long"] == 1.5  # only the 8.5 bar is longer than 3
    assert got["h1_mean_midpoint_long"] == 5.75
    assert got["h1_length_sum_over_filter"] == 10.5  # bars 2 and 8.5 pass 1.0
    assert got["h1_length_mean_over_filter"] == 5.25


def test_infinite_h1_bar_is_cut_at_filtration_max() -> None:
    got = features([H0, np.array([[1.0, INF]])], filtration_max=5.0, long_threshold=1.0)
    assert got["h1_longest_length"] == 4.0
    assert got["h1_mean_midpoint_long"] == 3.0
    assert got["h0_length_sum"] == 1 + 2 + 3 + 5
    assert got["h0_finite_length_sum"] == 6  # infinite bars are left out, whatever the cut


def test_no_qualifying_bar() -> None:
    got = features([np.array([[0.0, INF]]), np.empty((0, 2))])
    for name in ("h1_longest_birth", "h1_min_birth_long", "h1_mean_midpoint_long"):
        assert math.isnan(got[name]), name
    for name in (
        "h0_length_sum",
        "h1_length_sum",
        "h0_second_longest",
        "h0_third_longest",
        "h0_finite_length_sum",
        "h0_finite_length_mean",
        "h1_longest_length",
        "h1_length_sum_over_filter",
        "h1_length_mean_over_filter",
        "h1_count",
    ):
        assert got[name] == 0.0, name
    assert got["h0_count"] == 1.0
    assert math.isnan(got["spacing"])


def test_empty_cloud() -> None:
    got = features(barcodes(np.empty((0, 2))))
    assert got["h0_count"] == 0.0 and got["h1_count"] == 0.0 and got["h0_length_sum"] == 0.0


def test_ties_in_length_go_to_the_earliest_birth() -> None:
    h1 = np.array([[3.0, 5.0], [1.0, 3.0], [2.0, 4.0]])
    assert features([H0, h1])["h1_longest_birth"] == 1.0
    assert features([H0, h1[::-1]])["h1_longest_birth"] == 1.0


def test_square_lattice_closed_form() -> None:
    rows, cols, h = 5, 7, 4.0
    points = h * np.array([(i, j) for i in range(rows) for j in range(cols)], dtype=float)
    got = features(barcodes(points))
    n, cells = rows * cols, (rows - 1) * (cols - 1)
    assert got["spacing"] == pytest.approx(h)
    assert got["filtration_max"] == pytest.approx(h * np.sqrt(2), rel=1e-6)
    assert got["h0_finite_length_sum"] == pytest.approx((n - 1) * h)
    assert got["h0_length_sum"] == pytest.approx((n - 1) * h + np.sqrt(2) * h, rel=1e-6)
    assert got["h0_second_longest"] == pytest.approx(h)
    assert got["h1_count"] == cells
    assert got["h1_length_sum"] == pytest.approx(cells * (np.sqrt(2) - 1) * h, rel=1e-6)
    # An intact lattice's cell bars, (sqrt(2) - 1) spacing long, stay under the filter.
    assert got["h1_length_sum_over_filter"] == 0.0
    assert math.isnan(got["h1_min_birth_long"])


def study_region(seed: int = 0) -> np.ndarray:
    """42 blocks of a jittered 5 m mosaic nearest a 20 m opening (the study's region)."""
    rng = np.random.default_rng(seed)
    axis = np.arange(-30.0, 31.0, 5.0)
    gx, gy = np.meshgrid(axis, axis)
    blocks = np.c_[gx.ravel(), gy.ravel()] + rng.uniform(-0.5, 0.5, (axis.size**2, 2))
    blocks = blocks[np.hypot(*blocks.T) > 10.0]
    ids = np.arange(len(blocks))
    cloud, missing = region_cloud(blocks, ids, select_region(blocks, ids, np.zeros(2), k=42))
    assert missing == 0 and len(cloud) == 42
    return cloud


def test_defaults_single_out_the_tunnel_hole_on_the_study_region() -> None:
    got = features(barcodes(study_region()))
    assert 4.5 < got["spacing"] < 5.5
    # The opening is the one long bar; cell bars of the mosaic do not pass the thresholds.
    assert got["h1_longest_length"] > 2 * got["long_threshold"]
    assert got["h1_min_birth_long"] == got["h1_longest_birth"]
    assert got["h1_mean_midpoint_long"] == pytest.approx(
        got["h1_longest_birth"] + got["h1_longest_length"] / 2
    )
    assert got["h1_length_sum_over_filter"] < got["h1_length_sum"]


clouds = st.builds(
    lambda seed, n: np.random.default_rng(seed).uniform(-20, 20, (n, 2)),
    st.integers(0, 2**32 - 1),
    st.integers(3, 50),
)


@settings(max_examples=30, deadline=None)
@given(points=clouds, power=st.integers(-20, 20))
def test_scaling_the_cloud_scales_every_length_feature(points: np.ndarray, power: int) -> None:
    # A power of two scales every float64 distance and its float32 rounding exactly.
    factor = 2.0**power
    base, scaled = features(barcodes(points)), features(barcodes(points * factor))
    for name in [*LENGTH_FEATURES, "spacing", "long_threshold", "filter_value"]:
        if math.isnan(base[name]):
            assert math.isnan(scaled[name]), name
        else:
            assert scaled[name] == pytest.approx(base[name] * factor, rel=1e-12), name
    assert scaled["h0_count"] == base["h0_count"] and scaled["h1_count"] == base["h1_count"]


def test_scaling_by_an_arbitrary_factor() -> None:
    points = study_region(seed=3)
    base, scaled = features(barcodes(points)), features(barcodes(points * 3.7))
    for name in LENGTH_FEATURES:
        assert scaled[name] == pytest.approx(base[name] * 3.7, rel=1e-5), name


@pytest.mark.parametrize(
    ("diagrams", "kwargs", "message"),
    [
        ([H0], {}, "H0 and H1"),
        ([np.zeros((3, 3)), H1], {}, "shape"),
        ([H0, np.array([[2.0, 1.0]])], {}, "deaths >= births"),
        ([H0, np.array([[np.nan, 1.0]])], {}, "finite births"),
        ([H0, H1], {"long_threshold": -1.0}, "long_threshold"),
        ([H0, H1], {"filter_value": np.inf}, "filter_value"),
        ([H0, H1], {"filtration_max": np.nan}, "filtration_max"),
    ],
)
def test_bad_input_is_refused(diagrams: list, kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        features(diagrams, **kwargs)


def test_barcode_features_transformer() -> None:
    from sklearn.base import clone
    from sklearn.exceptions import NotFittedError

    from gprwarn.topology import BarcodeFeatures

    reference = study_region(seed=5)
    later = reference * 0.97  # the rock converges on the opening
    with pytest.raises(NotFittedError):
        BarcodeFeatures().transform([reference])
    model = clone(BarcodeFeatures(filter_value=1.0)).fit([reference])
    assert model.get_params() == {"long_threshold": None, "filter_value": 1.0}
    assert model.spacing_ == spacing(barcodes(reference)[0])
    assert model.long_threshold_ == 1.5 * model.spacing_ and model.filter_value_ == 1.0
    rows = model.transform([reference, later])
    assert rows.shape == (2, len(FEATURE_NAMES))
    assert list(model.get_feature_names_out()) == list(FEATURE_NAMES)
    # Thresholds stay those of the reference: the later cloud's spacing does not move them.
    expected = features(barcodes(later), long_threshold=model.long_threshold_, filter_value=1.0)
    np.testing.assert_array_equal(rows[1], [expected[name] for name in FEATURE_NAMES])
    longest = FEATURE_NAMES.index("h1_longest_length")
    assert rows[1, longest] == pytest.approx(0.97 * rows[0, longest], rel=1e-6)
