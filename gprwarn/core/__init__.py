"""The warning core: levels, the stored state, the rules and their engine (stdlib only).

``gprwarn status`` reads levels through this package on every cron run, so
nothing here imports numpy or anything outside the standard library.
"""

from gprwarn.core.levels import Finding, Level, Verdict, reason_of, severity, worst
from gprwarn.core.rules import (
    CoverageRule,
    H1DropRule,
    H1TrendRule,
    HoleCountRule,
    MovementRule,
    NoiseBandRule,
    Rule,
    RuleFactory,
    StaleRule,
    build_rules,
    evaluate,
    hold,
    lookback,
    register_rule,
    unregister_rule,
)
from gprwarn.core.state import (
    SAME_BLOCKS_DROP_STD,
    SAME_BLOCKS_REFERENCE,
    STALE_LEVELS,
    NoiseBand,
    Observation,
    Reference,
    WarningSettings,
    drop_band,
    hole_measure,
    observe,
    reference_length,
    relative_drop,
)

__all__ = [
    "SAME_BLOCKS_DROP_STD",
    "SAME_BLOCKS_REFERENCE",
    "STALE_LEVELS",
    "CoverageRule",
    "Finding",
    "H1DropRule",
    "H1TrendRule",
    "HoleCountRule",
    "Level",
    "MovementRule",
    "NoiseBand",
    "NoiseBandRule",
    "Observation",
    "Reference",
    "Rule",
    "RuleFactory",
    "StaleRule",
    "Verdict",
    "WarningSettings",
    "build_rules",
    "drop_band",
    "evaluate",
    "hold",
    "hole_measure",
    "lookback",
    "observe",
    "reason_of",
    "reference_length",
    "register_rule",
    "relative_drop",
    "severity",
    "unregister_rule",
    "worst",
]
