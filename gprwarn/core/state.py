"""The stored state the rules compare against, and the measures they read of it.

A site's :class:`Reference` (its reference epoch's longest H1 bar, H1 count
and noise band) and :class:`WarningSettings` are stored with the site as plain
JSON; an epoch is seen by the rules as an :class:`Observation`. The relative
drop of the longest H1 bar and its noise band at an epoch's uncertainty
(:func:`relative_drop`, :func:`drop_band`) are what the rules, the learned
model's inputs, ``status`` and the report all read.

Standard library only: ``gprwarn status`` goes through this module on every
cron run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass(frozen=True)
class Observation:
    """What the rules see of one epoch."""

    time_ns: int
    features: Mapping[str, float]
    sigma: float | None
    n_missing: int
    n_region: int
    #: The movement channel's statistics; empty where none were stored.
    movement: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class NoiseBand:
    """What measurement noise alone does to the reference region's barcode.

    Estimated at ``sigma``; ``drop_low``/``drop_high`` bound the relative drop
    of the longest H1 bar, ``count_high`` the number of H1 bars.
    ``drop_mean`` is the perturbed samples' mean drop (a bias of adding noise to
    noise, recorded, not used).
    """

    sigma: float
    drop_mean: float
    drop_std: float
    drop_low: float
    drop_high: float
    count_mean: float
    count_std: float
    count_high: float
    samples: int

    def drop_bounds(self, sigma: float | None) -> tuple[float, float]:
        """The band at another uncertainty, scaled linearly in sigma.

        For perturbations small against the block spacing the bar ends move
        linearly with the positions, so the band's width does too.
        """
        if sigma is None or self.sigma <= 0:
            return self.drop_low, self.drop_high
        ratio = sigma / self.sigma
        return self.drop_low * ratio, self.drop_high * ratio


@dataclass(frozen=True)
class Reference:
    """The reference epoch as the rules compare against it."""

    time_ns: int
    h1_longest_length: float
    h1_count: float
    sigma: float | None
    n_region: int
    band: NoiseBand | None
    #: Thresholds of features 9-12, fixed on the reference so epochs are comparable.
    long_threshold: float | None = None
    filter_value: float | None = None
    #: The region's reference positions in region order, so an epoch that misses
    #: blocks can be compared with the reference on the same blocks.
    region_positions: list[list[float]] | None = None
    #: Far-field blocks each epoch is registered on (the movement channel), their
    #: reference positions in the same order, and the opening centre the ring's
    #: convergence is measured towards. None for a site founded before them.
    anchor_ids: list[int] | None = None
    anchor_positions: list[list[float]] | None = None
    center: list[float] | None = None
    #: The survey's ``block_tracking``: "tracked", or "none" for a site whose surveys
    #: give no block identities (its region chosen again in every epoch, its hole
    #: measured by the longest H1 bar's death: docs/TOPOLOGY.md). A site keeps the
    #: mode it was founded with; ingest refuses a file of the other.
    block_tracking: str = "tracked"
    #: The reference's longest H1 bar's death (birth plus length): an untracked
    #: site's hole measure. None for a tracked site.
    h1_longest_death: float | None = None
    #: An untracked site's coverage circle about ``center`` (m): a later epoch's
    #: blocks counted in it replace the undetected region blocks a tracked site
    #: counts by id. None for a tracked site.
    coverage_radius: float | None = None
    #: An untracked site's reference blocks near its region, and the distance within
    #: which a later epoch's block counts as one of them (half the block spacing):
    #: its region is chosen only among blocks where the reference saw rock (or
    #: inside its ring). None for a tracked site.
    reference_blocks: list[list[float]] | None = None
    match_radius: float | None = None

    @property
    def tracked(self) -> bool:
        return self.block_tracking == "tracked"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Reference:
        band = data.get("band")
        return cls(
            time_ns=int(data["time_ns"]),
            h1_longest_length=float(data["h1_longest_length"]),
            h1_count=float(data["h1_count"]),
            sigma=None if data.get("sigma") is None else float(data["sigma"]),
            n_region=int(data["n_region"]),
            band=None if band is None else NoiseBand(**band),
            long_threshold=data.get("long_threshold"),
            filter_value=data.get("filter_value"),
            region_positions=data.get("region_positions"),
            anchor_ids=data.get("anchor_ids"),
            anchor_positions=data.get("anchor_positions"),
            center=data.get("center"),
            block_tracking=str(data.get("block_tracking", "tracked")),
            h1_longest_death=data.get("h1_longest_death"),
            coverage_radius=data.get("coverage_radius"),
            reference_blocks=data.get("reference_blocks"),
            match_radius=data.get("match_radius"),
        )


#: What a stale site reads as: the worse of its last level and UNKNOWN, or UNKNOWN.
STALE_LEVELS: tuple[str, ...] = ("keep", "unknown")


@dataclass(frozen=True)
class WarningSettings:
    """The warning thresholds of a site (docs/MONITORING.md gives the reasons).

    Attributes
    ----------
    band_z
        Half-width of the noise band in standard deviations of the perturbed
        drop. 4 keeps the false-alarm chance of a Gaussian drop below 1 in
        15,000 per epoch, so about 1 in 300 over a 50-epoch quiet site.
    critical_factor
        CRITICAL when the drop exceeds this many times the band's upper edge.
    trend_epochs
        CRITICAL when the drop was beyond the band and grew over this many
        consecutive epochs.
    count_margin
        WARNING when the H1 count exceeds the noise band's upper count by more
        than this many bars; None disables the rule.
    max_missing_fraction
        UNKNOWN when more than this fraction of the region's blocks is missing.
    noise_samples
        Perturbations of the reference used to estimate the noise band.
    region_size
        Blocks in the region of interest (the study's 42).
    stale_after_s
        ``status`` calls the site stale when the latest epoch is older than
        this many seconds; None means never stale.
    stale_level
        What a stale site reads as (one of :data:`STALE_LEVELS`): ``"keep"``,
        the worse of its last level and UNKNOWN (a CRITICAL site stays
        CRITICAL); ``"unknown"``, UNKNOWN whatever its last level.
    """

    band_z: float = 4.0
    critical_factor: float = 3.0
    trend_epochs: int = 3
    count_margin: float | None = None
    max_missing_fraction: float = 0.25
    noise_samples: int = 64
    region_size: int = 42
    stale_after_s: float | None = None
    stale_level: str = "keep"
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> WarningSettings:
        known = {f for f in cls.__dataclass_fields__}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown warning settings: {', '.join(sorted(unknown))}")
        # Settings stored before a field existed lack it and take its default.
        settings = cls(**data)
        if settings.stale_level not in STALE_LEVELS:
            raise ValueError(
                f"stale_level must be one of {', '.join(STALE_LEVELS)}, "
                f"not {settings.stale_level!r}"
            )
        return settings


#: Per-epoch feature: the reference's longest H1 bar on the blocks detected in that epoch.
SAME_BLOCKS_REFERENCE = "reference_h1_longest_length"
#: Per-epoch feature: the noise band's standard deviation of the relative drop,
#: estimated again on the blocks detected in that epoch (at the band's sigma).
SAME_BLOCKS_DROP_STD = "reference_h1_drop_std"


def reference_measure(reference: Reference) -> float:
    """The reference's :func:`hole_measure` on its whole region: its longest H1 bar, or on
    an untracked site that bar's death."""
    if not reference.tracked and reference.h1_longest_death is not None:
        return float(reference.h1_longest_death)
    return reference.h1_longest_length


def reference_length(reference: Reference, observation: Observation) -> float:
    """The longest H1 bar of the reference, on the blocks this epoch detected.

    An undetected block changes the barcode by far more than position noise
    (one missing block of a 42-block ring moves the longest H1 bar by tens of
    per cent), so an epoch is compared with the reference cloud less the same
    blocks. Ingest computes that length when blocks are missing; otherwise the
    whole reference applies (:func:`reference_measure`). An untracked site has no
    same blocks: its reference is the longest bar's death.
    """
    if reference.tracked or reference.h1_longest_death is None:
        same_blocks = float(observation.features.get(SAME_BLOCKS_REFERENCE, math.nan))
        if math.isfinite(same_blocks) and same_blocks > 0:
            return same_blocks
    return reference_measure(reference)


def hole_measure(reference: Reference, features: Mapping[str, float]) -> float:
    """What the drop rules measure the hole by in an epoch's ``features``; 0 once it closed.

    The longest H1 bar's length on a tracked site. On an untracked site its
    death (birth plus length): a block that comes or goes at the edge of a
    region chosen again in every epoch, or a ring block undetected, moves the
    bar's birth by up to a block spacing, and its death, the scale at which
    the hole fills in, hardly at all (docs/TOPOLOGY.md).
    """
    length = float(features.get("h1_longest_length", math.nan))
    if not math.isfinite(length):
        return 0.0  # no finite H1 bar left: the hole has closed
    if reference.tracked:
        return length
    return float(features.get("h1_longest_birth", math.nan)) + length


def relative_drop(reference: Reference, observation: Observation) -> float:
    """``(L_ref - L) / L_ref`` of the hole's measure; positive when the hole shrinks.

    ``L`` is :func:`hole_measure` (the longest H1 bar's length, its death on an
    untracked site), ``L_ref`` the reference's, on a tracked site on the same
    blocks (:func:`reference_length`).
    """
    length = hole_measure(reference, observation.features)
    length_ref = reference_length(reference, observation)
    return (length_ref - length) / length_ref


def observe(epoch: Any) -> Observation:
    """What the rules see of a stored epoch (an ``EpochSummary`` or an ``EpochRecord``)."""
    n_region = getattr(epoch, "n_region", None)
    if n_region is None:
        n_region = len(epoch.region_positions)
    return Observation(
        time_ns=epoch.time_ns,
        features=epoch.features,
        sigma=epoch.sigma,
        n_missing=epoch.n_missing,
        n_region=int(n_region),
        movement=getattr(epoch, "movement", None) or {},
    )


def drop_band(reference: Reference, observation: Observation) -> tuple[float, float] | None:
    """The noise band of the relative drop at this epoch's uncertainty, or None if unknown.

    For an epoch that missed region blocks the band is the reference's or the
    one estimated on the detected blocks (:data:`SAME_BLOCKS_DROP_STD`),
    whichever is wider: without a boundary block the hole is held by fewer
    blocks and noise moves its bar more (up to twice as much, measured), and
    the narrower reference band raised WARNINGs on quiet sites that missed a
    tenth of their blocks.
    """
    band = reference.band
    if band is None:
        return None
    sigma = observation.sigma if observation.sigma is not None else reference.sigma
    low, high = band.drop_bounds(sigma)
    same_blocks = float(observation.features.get(SAME_BLOCKS_DROP_STD, math.nan))
    if math.isfinite(same_blocks) and band.drop_std > 0 and same_blocks > band.drop_std:
        widen = same_blocks / band.drop_std
        low, high = low * widen, high * widen
    return low, high


# ---------------------------------------------------------------- movement

#: Bound on ``move_convergence_z`` (N(0, 1) under noise alone): 4 standard deviations,
#: as the noise band's ``band_z``.
CONVERGENCE_Z = 4.0

# ``move_unusable`` codes; 0 is usable. Floats in the stored features.
USABLE = 0
NO_SIGMA = 1
FEW_ANCHORS = 2
DEGENERATE = 3
NO_CONSENSUS = 4
FEW_BLOCKS = 5

#: What each ``move_unusable`` code means, for a finding.
UNUSABLE_REASONS: dict[int, str] = {
    NO_SIGMA: "no position uncertainty: movement cannot be compared with its noise",
    FEW_ANCHORS: "too few far-field anchors to register the survey on the reference",
    DEGENERATE: "the anchors are collinear or clustered: the survey's rotation is not determined",
    NO_CONSENSUS: "the anchors agree on no one rigid motion: the survey cannot be registered",
    FEW_BLOCKS: "fewer than 3 region blocks detected in both epochs",
}


def describe_unusable(values: Mapping[str, float]) -> str:
    """The reason stored ``values`` of :func:`movement_statistics` are unusable, "" if usable.

    Standard library only, so a rule that reads stored features can give it.
    """
    code = values.get("move_unusable", math.nan)
    if code == USABLE:
        return ""
    if not isinstance(code, int | float) or not math.isfinite(code):
        return "no movement statistics stored"
    text = UNUSABLE_REASONS.get(int(code), f"movement unusable (code {code})")
    anchors = values.get("reg_anchors", math.nan)
    blocks = values.get("move_blocks", math.nan)
    if int(code) in (FEW_ANCHORS, NO_CONSENSUS, DEGENERATE) and math.isfinite(anchors):
        text += f" ({int(anchors)} anchors kept)"
    if int(code) == FEW_BLOCKS and math.isfinite(blocks):
        text += f" ({int(blocks)} detected)"
    return text
