"""Warning levels, the order in which they win, and the findings that raise them.

Standard library only: ``gprwarn status`` reads every stored level through
this module on each cron run.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Any


class Level(IntEnum):
    """Warning levels; the values are the monitoring-plugin exit codes."""

    OK = 0
    WARNING = 1
    CRITICAL = 2
    UNKNOWN = 3


#: Which level wins when several apply: CRITICAL over WARNING over UNKNOWN over OK.
#: A site we cannot read must not hide one that is collapsing, and a site we cannot
#: read is worse news than one that is fine.
SEVERITY: Mapping[Level, int] = {
    Level.OK: 0,
    Level.UNKNOWN: 1,
    Level.WARNING: 2,
    Level.CRITICAL: 3,
}


def severity(level: Level | int | str) -> int:
    """The rank of ``level`` in :data:`SEVERITY` (a name such as ``"CRITICAL"`` too)."""
    return SEVERITY[Level[level] if isinstance(level, str) else Level(level)]


def worst(levels: Iterable[Level | int]) -> Level:
    """The most severe of ``levels`` (OK for none)."""
    return max((Level(x) for x in levels), key=severity, default=Level.OK)


def reason_of(findings: Sequence[Mapping[str, Any]], default: str = "") -> str:
    """What stored findings say, one ``rule: reason`` each, worst first as stored."""
    return "; ".join(f"{f['rule']}: {f['reason']}" for f in findings) or default


@dataclass(frozen=True)
class Finding:
    """A level raised by one rule, and why."""

    rule: str
    level: Level
    reason: str
    value: float | None = None
    threshold: float | None = None
    #: What the finding was measured on: "topology" (the barcode), "movement"
    #: (the registered block displacements) or "survey" (coverage, age); the
    #: engine sets it from the rule.
    channel: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "rule": self.rule,
            "level": self.level.name,
            "reason": self.reason,
            "value": self.value,
            "threshold": self.threshold,
            "channel": self.channel,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Finding:
        return cls(
            rule=str(data["rule"]),
            level=Level[str(data["level"])],
            reason=str(data["reason"]),
            value=data.get("value"),
            threshold=data.get("threshold"),
            channel=str(data.get("channel", "")),
        )


@dataclass(frozen=True)
class Verdict:
    """The level of one epoch and every finding above OK (the worst first)."""

    level: Level
    findings: tuple[Finding, ...]

    @property
    def reason(self) -> str:
        return reason_of([f.to_dict() for f in self.findings], "no rule raised a level")
