"""The warning rules, their registry and the engine that applies them to a site's history.

An epoch's level is the worst level any rule raises for it; each raised level
carries the rule that raised it and why (a :class:`~gprwarn.core.levels.Finding`).
Rules see the site's :class:`~gprwarn.core.state.Reference` and the site's
history of epochs in time order, so a rule may look back (the trend rule
does). A new rule implements :class:`Rule` and joins every site's evaluation
through :func:`register_rule`; the learned model joins a site's rules in the
site pipeline (:func:`gprwarn.site.assess.site_rules`), which is the layer that
knows about models.

The study's criterion, made robust (docs/MONITORING.md explains the numbers):

``h1_drop``
    The relative drop ``d = (L_ref - L) / L_ref`` of the longest H1 bar (the
    tunnel's own hole) against the reference epoch. WARNING when ``d`` leaves
    the band that measurement noise alone would produce; CRITICAL when it is
    ``critical_factor`` times beyond it.
``h1_trend``
    CRITICAL when the drop has been beyond the noise band for
    ``trend_epochs`` consecutive epochs and grew at every one of them: the
    study's "after the boundary, damage accelerates".
``h1_count``
    WARNING when the number of H1 bars exceeds what noise gives on the
    reference by more than ``count_margin`` (loosened rock opens holes).
``coverage``
    UNKNOWN when too many region blocks were not detected to trust the rest.
``noise_band``
    UNKNOWN when the noise band is so wide that the drop rule's CRITICAL line
    lies beyond a meaningful drop: the site cannot see a convergence.
``stale``
    In ``status``, when the latest survey is older than allowed: UNKNOWN for
    an OK site, a WARNING or CRITICAL site keeps its level with ``stale`` in
    the reason (:class:`StaleRule`, judged against the clock, not the history).

The noise band is estimated from the survey's ``position_sigma`` by perturbing
the reference region (:func:`gprwarn.noise.estimate_noise_band`), never a fixed
number.

Standard library only: ``gprwarn status`` reads levels through this package.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from gprwarn.core.levels import Finding, Level, Verdict, severity, worst
from gprwarn.core.state import (
    CONVERGENCE_Z,
    STALE_LEVELS,
    Observation,
    Reference,
    WarningSettings,
    describe_unusable,
    drop_band,
    relative_drop,
)


class Rule(ABC):
    """One warning rule.

    ``name`` is what its findings are called. ``lookback`` is how many epochs
    before the evaluated one the rule reads; the engine loads at least that
    many when it re-evaluates a tail of history.
    """

    @property
    @abstractmethod
    def name(self) -> str:
        """What the rule's findings are called."""

    @property
    def lookback(self) -> int:
        return 0

    @property
    def channel(self) -> str:
        """What the rule reads: "topology", "movement" or "survey" (docs/MONITORING.md)."""
        return "topology"

    @abstractmethod
    def evaluate(
        self, reference: Reference, history: Sequence[Observation], index: int
    ) -> Finding | None:
        """The finding for ``history[index]``, or None when the rule has nothing to say."""


@dataclass(frozen=True)
class CoverageRule(Rule):
    """UNKNOWN when too few region blocks were detected for the barcode to mean anything."""

    max_missing_fraction: float = 0.25
    name: str = "coverage"

    @property
    def channel(self) -> str:
        return "survey"

    def evaluate(
        self, reference: Reference, history: Sequence[Observation], index: int
    ) -> Finding | None:
        obs = history[index]
        fraction = obs.n_missing / max(obs.n_region, 1)
        if fraction > self.max_missing_fraction or obs.n_region - obs.n_missing < 3:
            return Finding(
                self.name,
                Level.UNKNOWN,
                f"{obs.n_missing} of {obs.n_region} region blocks not detected "
                f"(more than {self.max_missing_fraction:.0%})",
                fraction,
                self.max_missing_fraction,
            )
        return None


@dataclass(frozen=True)
class H1DropRule(Rule):
    """The study's criterion: the longest H1 bar's drop against its noise band."""

    critical_factor: float = 3.0
    name: str = "h1_drop"

    def evaluate(
        self, reference: Reference, history: Sequence[Observation], index: int
    ) -> Finding | None:
        obs = history[index]
        bounds = drop_band(reference, obs)
        if bounds is None:
            return Finding(
                self.name,
                Level.UNKNOWN,
                "no position uncertainty (position_sigma or sigma) to estimate the noise band",
            )
        high = bounds[1]
        drop = relative_drop(reference, obs)
        critical = self.critical_factor * high
        if drop > critical:
            return Finding(
                self.name,
                Level.CRITICAL,
                f"longest H1 bar dropped {drop:.2%}, more than {self.critical_factor:g}x "
                f"its noise band ({high:.2%})",
                drop,
                critical,
            )
        if drop > high:
            return Finding(
                self.name,
                Level.WARNING,
                f"longest H1 bar dropped {drop:.2%}, beyond its noise band ({high:.2%})",
                drop,
                high,
            )
        return None


@dataclass(frozen=True)
class H1TrendRule(Rule):
    """CRITICAL when the drop stayed beyond the band and grew for ``epochs`` epochs."""

    epochs: int = 3
    name: str = "h1_trend"

    @property
    def lookback(self) -> int:
        return self.epochs - 1

    def evaluate(
        self, reference: Reference, history: Sequence[Observation], index: int
    ) -> Finding | None:
        if self.epochs < 2 or index + 1 < self.epochs:
            return None
        window = history[index + 1 - self.epochs : index + 1]
        drops = [relative_drop(reference, obs) for obs in window]
        bands = [drop_band(reference, obs) for obs in window]
        if any(b is None for b in bands):
            return None
        beyond = all(d > b[1] for d, b in zip(drops, bands, strict=True))  # type: ignore[index]
        growing = all(later > earlier for earlier, later in itertools.pairwise(drops))
        if beyond and growing:
            return Finding(
                self.name,
                Level.CRITICAL,
                f"longest H1 bar beyond its noise band and dropping for {self.epochs} epochs "
                f"({drops[0]:.2%} to {drops[-1]:.2%})",
                drops[-1] - drops[0],
                0.0,
            )
        return None


@dataclass(frozen=True)
class HoleCountRule(Rule):
    """WARNING when there are more H1 bars than noise gives on the reference, by a margin."""

    margin: float = 3.0
    name: str = "h1_count"

    def evaluate(
        self, reference: Reference, history: Sequence[Observation], index: int
    ) -> Finding | None:
        if reference.band is None:
            return None
        count = float(history[index].features.get("h1_count", math.nan))
        limit = reference.band.count_high + self.margin
        if count > limit:
            return Finding(
                self.name,
                Level.WARNING,
                f"{count:g} H1 bars, more than noise gives ({reference.band.count_high:g}) "
                f"plus {self.margin:g}",
                count,
                limit,
            )
        return None


#: The deepest drop of the longest H1 bar a site's CRITICAL line may lie at
#: (``critical_factor`` times the band's upper edge) for the drop rule to see a
#: convergence before collapse: 30 % is about 3 m of wall convergence around
#: the tests' 20 m opening, three times the 1 m that CRITICAL must come before
#: (docs/MONITORING.md). Complete references at 2 cm give 1-2 % bands.
MAX_CRITICAL_DROP = 0.3


@dataclass(frozen=True)
class NoiseBandRule(Rule):
    """UNKNOWN when the noise band is too wide for the drop rule to see a convergence.

    A reference measured too coarsely, or held by too few blocks, gives a band
    so wide that its CRITICAL line lies beyond :data:`MAX_CRITICAL_DROP`; an
    epoch inside it is not OK but unknown, and says so. A drop beyond the wide
    band is still the drop rule's WARNING or CRITICAL, which rank above.
    """

    critical_factor: float = 3.0
    max_critical_drop: float = MAX_CRITICAL_DROP
    name: str = "noise_band"

    def evaluate(
        self, reference: Reference, history: Sequence[Observation], index: int
    ) -> Finding | None:
        bounds = drop_band(reference, history[index])
        if bounds is None:
            return None  # the drop rule says there is no band at all
        critical = self.critical_factor * bounds[1]
        if critical <= self.max_critical_drop:
            return None
        return Finding(
            self.name,
            Level.UNKNOWN,
            f"noise band {bounds[1]:.2%} too wide: CRITICAL only beyond a {critical:.0%} drop "
            f"(at most {self.max_critical_drop:.0%}); a convergence inside it cannot be seen",
            critical,
            self.max_critical_drop,
        )


@dataclass(frozen=True)
class StaleRule:
    """A site whose latest survey is older than ``max_age_s`` seconds: stale.

    Judged by ``status`` against the clock rather than by the engine against
    the history, so it is not a :class:`Rule`: the stored levels stay what the
    surveys gave, and the same store read later can say stale.

    ``stale_level`` says what a stale site reads as. ``"keep"`` (the default):
    the worse of the last level and UNKNOWN, so a CRITICAL or WARNING site
    whose surveys stopped arriving stays CRITICAL or WARNING, with ``stale``
    in its reason (many set-ups do not page on UNKNOWN, and rock that was
    converging when the radar went quiet has not recovered); an OK site turns
    UNKNOWN (an old OK is not an OK). ``"unknown"``: UNKNOWN whatever the last
    level was.
    """

    max_age_s: float
    stale_level: str = "keep"
    name: str = "stale"

    def __post_init__(self) -> None:
        if self.stale_level not in STALE_LEVELS:
            raise ValueError(
                f"stale_level must be one of {', '.join(STALE_LEVELS)}, not {self.stale_level!r}"
            )

    def evaluate(self, age_s: float, level: Level) -> Finding | None:
        """The finding for a latest epoch ``age_s`` old whose stored level is ``level``."""
        if age_s <= self.max_age_s:
            return None
        old = (
            f"latest survey is {age_s / 86400:.1f} d old, "
            f"older than {self.max_age_s / 86400:.3g} d"
        )
        if self.stale_level == "keep" and severity(level) > severity(Level.UNKNOWN):
            return Finding(
                self.name, level, f"{old}; {level.name} kept from it", age_s, self.max_age_s
            )
        return Finding(
            self.name,
            Level.UNKNOWN,
            f"{old} (the level before was {level.name})",
            age_s,
            self.max_age_s,
        )


@dataclass(frozen=True)
class MovementRule(Rule):
    """The movement key: WARNING when the registered region blocks moved more than noise explains.

    Reads what ingest stored of :func:`gprwarn.movement.movement_statistics`
    (each epoch registered on the reference's far-field blocks, so a
    survey-frame error moves nothing): the ring's pooled convergence towards
    the opening over its noise, and the largest single block displacement over
    its noise against the threshold ingest stored with it (``move_max_z_limit``,
    what noise alone exceeds once in 15,000 epochs over the region's blocks).
    Never CRITICAL: amber means "look closer, survey more often"; red is the
    topology's key. UNKNOWN, with the reason, where the epoch could not be
    registered or has no uncertainty; nothing at all for an epoch stored before
    the movement channel existed. Off on an untracked site (no block can be
    followed), with an OK note that says so on every epoch.
    """

    convergence_z: float = CONVERGENCE_Z
    name: str = "movement"

    @property
    def channel(self) -> str:
        return "movement"

    def evaluate(
        self, reference: Reference, history: Sequence[Observation], index: int
    ) -> Finding | None:
        # (Stored movement alone decides otherwise: the reference may be left out.)
        if reference is not None and not reference.tracked:
            # Not UNKNOWN: nothing is wrong with an untracked survey, its topology
            # is watched in full; the note says which key is off and why.
            return Finding(self.name, Level.OK, UNTRACKED_MOVEMENT)
        f = history[index].movement
        if "move_unusable" not in f:
            return None
        unusable = describe_unusable(f)
        if unusable:
            return Finding(self.name, Level.UNKNOWN, f"movement not measured: {unusable}")
        conv, conv_z = float(f["move_convergence"]), float(f["move_convergence_z"])
        max_m, max_z = float(f["move_max"]), float(f["move_max_z"])
        limit = float(f.get("move_max_z_limit", math.inf))
        # The statistic furthest beyond its own threshold speaks for the epoch.
        ratios = {"convergence": conv_z / self.convergence_z, "block": max_z / limit}
        which = max(ratios, key=ratios.__getitem__)
        if ratios[which] <= 1.0:
            return None
        if which == "convergence":
            reason = (
                f"the ring converged {1000 * conv:.0f} mm towards the opening, "
                f"{conv_z:.1f} sigma (noise: {self.convergence_z:g})"
            )
            return Finding(self.name, Level.WARNING, reason, conv_z, self.convergence_z)
        reason = (
            f"a region block moved {1000 * max_m:.0f} mm, {max_z:.1f} sigma "
            f"(noise alone: {limit:.1f})"
        )
        return Finding(self.name, Level.WARNING, reason, max_z, limit)


#: Why an untracked site has no movement key.
UNTRACKED_MOVEMENT = (
    "off: the blocks are untracked (block_tracking = none), so no block can be followed "
    "from survey to survey and no displacement measured; the topology key alone warns"
)


RuleFactory = Callable[[WarningSettings], "Rule | None"]

_FACTORIES: dict[str, RuleFactory] = {
    "coverage": lambda s: CoverageRule(s.max_missing_fraction),
    "h1_drop": lambda s: H1DropRule(s.critical_factor),
    "h1_trend": lambda s: H1TrendRule(s.trend_epochs),
    "h1_count": lambda s: None if s.count_margin is None else HoleCountRule(s.count_margin),
    "noise_band": lambda s: NoiseBandRule(s.critical_factor),
    "movement": lambda s: MovementRule(),
}


def register_rule(name: str, factory: RuleFactory) -> None:
    """Add a rule to every site's evaluation (a factory returning None opts out)."""
    if name in _FACTORIES:
        raise ValueError(f"a rule named {name!r} is already registered")
    _FACTORIES[name] = factory


def unregister_rule(name: str) -> None:
    """Remove a rule added by :func:`register_rule`."""
    _FACTORIES.pop(name)


def build_rules(settings: WarningSettings) -> list[Rule]:
    """The registered rules a site with these settings is evaluated by (no learned model)."""
    rules = [factory(settings) for factory in _FACTORIES.values()]
    return [r for r in rules if r is not None]


def evaluate(
    rules: Sequence[Rule], reference: Reference, history: Sequence[Observation], index: int
) -> Verdict:
    """The level of ``history[index]``.

    A coverage finding (UNKNOWN) stops the other rules: a barcode of too few
    blocks says nothing about the hole, in either direction.
    """
    findings: list[Finding] = []
    for rule in rules:
        finding = rule.evaluate(reference, history, index)
        if finding is None:
            continue
        # A registered rule need not subclass Rule (duck typing): no channel is topology.
        channel = finding.channel or getattr(rule, "channel", "topology")
        findings.append(dataclasses.replace(finding, channel=channel))
        if isinstance(rule, CoverageRule):
            break
    findings.sort(key=lambda f: -severity(f.level))
    level = worst([f.level for f in findings])
    return Verdict(level, tuple(findings))


def hold(verdict: Verdict, previous: Level | None) -> Verdict:
    """Keep a raised level through an epoch that cannot be evaluated.

    A collapsing crown loses blocks from the survey (fallen, buried, out of
    the radar's reach): an epoch too gappy to evaluate after a WARNING or
    CRITICAL must not lower the alarm to UNKNOWN, which ranks below them. The
    previous level is kept, with the coverage finding saying why.
    """
    gappy = verdict.level == Level.UNKNOWN and any(f.rule == "coverage" for f in verdict.findings)
    if not gappy or previous is None or previous not in (Level.WARNING, Level.CRITICAL):
        return verdict
    held = Finding(
        "coverage",
        previous,
        f"{verdict.findings[0].reason}; {previous.name} held from the last usable epoch",
        verdict.findings[0].value,
        verdict.findings[0].threshold,
    )
    return Verdict(previous, (held,))


def lookback(rules: Sequence[Rule]) -> int:
    """How many earlier epochs evaluating one epoch can read."""
    return max((r.lookback for r in rules), default=0)
