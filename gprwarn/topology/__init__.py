"""Persistent homology of block clouds: exact Rips barcodes, the fourteen features, the region.

``barcodes`` computes exact H0/H1 diagrams without a dense distance matrix,
``features`` turns them into the study's Table 1, and ``select_region`` /
``region_cloud`` pick and follow the blocks around the opening.
"""

from gprwarn.topology.barcodes import barcodes, rips_threshold
from gprwarn.topology.features import EXTRA_NAMES, FEATURE_NAMES, features, spacing
from gprwarn.topology.region import (
    nearest_blocks,
    region_cloud,
    seen_by_reference,
    select_region,
)

__all__ = [
    "EXTRA_NAMES",
    "FEATURE_NAMES",
    "BarcodeFeatures",
    "barcodes",
    "features",
    "nearest_blocks",
    "region_cloud",
    "rips_threshold",
    "seen_by_reference",
    "select_region",
    "spacing",
]


def __getattr__(name: str) -> object:
    # BarcodeFeatures needs scikit-learn; import it only when asked for.
    if name == "BarcodeFeatures":
        from gprwarn.topology.estimator import BarcodeFeatures

        return BarcodeFeatures
    raise AttributeError(f"module 'gprwarn.topology' has no attribute {name!r}")
