"""The names of the stored barcode features, in their order (standard library only).

:mod:`gprwarn.topology.features` computes them; ``gprwarn status`` and
``history`` name their columns with them without importing numpy.
"""

from __future__ import annotations

#: The study's Table 1, in its order.
FEATURE_NAMES: tuple[str, ...] = (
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

#: Keys after the fourteen: the quantities the thresholds were derived from.
EXTRA_NAMES: tuple[str, ...] = ("spacing", "long_threshold", "filter_value", "filtration_max")

#: Distances of an epoch's diagrams to the reference's (m): a classic early
#: signal (diagram distances of granular force networks rise before slip).
#: :func:`gprwarn.topology.distances.diagram_distances` computes them.
DISTANCE_NAMES: tuple[str, ...] = (
    "h0_bottleneck_reference",
    "h0_wasserstein_reference",
    "h1_bottleneck_reference",
    "h1_wasserstein_reference",
)
