"""Skill of the learned warning against two simple alarms, on labelled sequences.

Every method gives each epoch a level (OK, WARNING, CRITICAL); the scores are:

- the **confusion table** of true damage state (:mod:`gprwarn.learn.labels`)
  against level, per epoch (for the model, WARNING is its "damaged" and
  CRITICAL its "collapse imminent", so the table is its confusion matrix);
- **detection**: the share of collapse-imminent epochs given CRITICAL, and
  given any alarm (WARNING or CRITICAL);
- **over-warning**: the share of damaged epochs given CRITICAL, and how many
  blast sequences that never collapse were kept below CRITICAL throughout;
- **false alarms**: the share of the quiet sequences' epochs (the reference
  epoch left out: every method is 0 there by construction) given any alarm;
- **lead time** per collapsing sequence: the collapse epoch
  (:func:`gprwarn.learn.labels.collapse_from_truth`) minus the first epoch after
  the reference with an alarm (first WARNING-or-CRITICAL, and first CRITICAL);
  positive means warned before the crown passed the collapse definition;
  ``None`` when the method never alarmed.

Methods:

``model``
    The learned rule alone (:class:`gprwarn.learn.rule.LearnedRule`).
``displacement``
    Conventional deformation monitoring on the GPR positions: the largest
    displacement of any region block since the reference epoch, in units of
    the epoch's position uncertainty. Its WARNING and CRITICAL thresholds are
    set on the evaluated quiet sequences to give the same false-alarm rates
    as the model's WARNING-or-CRITICAL and CRITICAL (the smallest thresholds
    that do not exceed them).
``displacement_damaged``
    The same statistic with its CRITICAL threshold set instead to give the
    model's rate of CRITICAL on *damaged* epochs (blasted rock that is not
    about to collapse), its WARNING threshold as ``displacement``'s: the
    displacement alarm made as reluctant to escalate as the model, to see
    what lead time is left then.
``h1_fixed``
    The study's fixed criterion: CRITICAL once the longest H1 bar is more than
    0.6 % below the reference epoch's (:data:`STUDY_DROP`).
``rules``
    The monitoring core's noise-band rules on the barcode (``h1_drop``,
    ``h1_trend``, ``coverage``...), without the model, for context.
``movement``
    The movement key alone (:class:`gprwarn.core.MovementRule`): WARNING only.
``two_key``
    The worst of ``rules``, ``model`` and ``movement`` at every epoch: the
    level a site created by ``gprwarn ingest`` (model on by default) shows,
    the core's hold of a raised level through a too gappy epoch aside.

And two diagnostics:

``rules_and_model``
    The topology key: the worst of ``rules`` and ``model``, what was shipped
    before the movement channel.
``model_ungated``
    For a gated model (:data:`gprwarn.learn.predict.GATE`), the same model
    with its gate removed: the classifier alone decides every epoch. Not a
    method anyone runs; it shows what the gate does.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from gprwarn.core import Level, relative_drop
from gprwarn.formatting import markdown_table
from gprwarn.learn import labels
from gprwarn.learn.dataset import SiteSequence
from gprwarn.plotting import own_style, pyplot
from gprwarn.site.forecast import SHIPPED

#: The study's collapse boundary: the longest H1 bar 0.6 % below the natural state.
STUDY_DROP = 0.006

METHODS = (
    "two_key",
    "movement",
    "model",
    "displacement",
    "displacement_damaged",
    "h1_fixed",
    "rules",
)
#: Extra rows of the tables when present (see the module docstring).
DIAGNOSTICS = ("rules_and_model", "model_ungated")

_LEVEL_NAMES = ("OK", "WARNING", "CRITICAL")


def _alarm_level(level: Level) -> int:
    """OK/UNKNOWN -> 0, WARNING -> 1, CRITICAL -> 2 (UNKNOWN is no alarm)."""
    return {Level.WARNING: 1, Level.CRITICAL: 2}.get(Level(level), 0)


def model_levels(model: Any, seq: SiteSequence) -> npt.NDArray[np.int64]:
    """The learned rule's level (0, 1, 2) for every epoch of a sequence."""
    from gprwarn.learn.rule import LearnedRule

    rule = LearnedRule(model)
    out = np.zeros(seq.n_epochs, dtype=np.int64)
    for k in range(seq.n_epochs):
        finding = rule.evaluate(seq.reference, seq.observations, k)
        out[k] = 0 if finding is None else _alarm_level(finding.level)
    out[seq.reference_index] = 0
    return out


#: The channels of the topology key: the barcode rules (coverage reads the survey).
TOPOLOGY = ("topology", "survey")
#: The movement key alone (coverage still stops it on a too gappy epoch).
MOVEMENT = ("movement", "survey")


def rules_levels(
    seq: SiteSequence, settings: Any = None, channels: Sequence[str] = TOPOLOGY
) -> npt.NDArray[np.int64]:
    """The core rules' level for every epoch, from the rules of ``channels`` only.

    No learned model: the core has none. ``channels`` ``TOPOLOGY`` gives the
    noise-band rules on the barcode, ``MOVEMENT`` the movement key, both
    together the core's level.
    """
    from gprwarn.core import WarningSettings, build_rules, evaluate

    rules = [
        r
        for r in build_rules(settings or WarningSettings())
        if getattr(r, "channel", "topology") in channels
    ]
    out = np.zeros(seq.n_epochs, dtype=np.int64)
    for k in range(seq.n_epochs):
        out[k] = _alarm_level(evaluate(rules, seq.reference, seq.observations, k).level)
    out[seq.reference_index] = 0
    return out


def h1_fixed_levels(seq: SiteSequence, drop: float = STUDY_DROP) -> npt.NDArray[np.int64]:
    """CRITICAL (2) where the longest H1 bar is more than ``drop`` below the reference's."""
    drops = np.array([relative_drop(seq.reference, obs) for obs in seq.observations])
    out = np.where(drops > drop, 2, 0).astype(np.int64)
    out[seq.reference_index] = 0
    return out


def displacement_statistic(seq: SiteSequence) -> npt.NDArray[np.float64]:
    """Largest region-block displacement since the reference, over the epoch's uncertainty.

    Blocks not detected in the epoch or the reference are left out; an epoch
    without uncertainty is scored in metres. NaN when no block is in both.
    """
    ref = seq.region_positions[seq.reference_index]
    moved = np.linalg.norm(seq.region_positions - ref[None], axis=2)
    with np.errstate(invalid="ignore"):
        worst = np.array([np.nanmax(m) if np.isfinite(m).any() else np.nan for m in moved])
    sigma = np.where(np.isfinite(seq.sigma) & (seq.sigma > 0), seq.sigma, 1.0)
    return worst / sigma


def displacement_levels(
    sequences: Sequence[SiteSequence],
    stats: Sequence[npt.NDArray[np.float64]],
    warning: float,
    critical: float,
) -> list[npt.NDArray[np.int64]]:
    """The displacement alarm's levels at these thresholds (the reference epoch is OK)."""
    out = []
    for seq, x in zip(sequences, stats, strict=True):
        levels = np.where(x > critical, 2, np.where(x > warning, 1, 0)).astype(np.int64)
        levels[seq.reference_index] = 0
        out.append(levels)
    return out


def calibrate_threshold(quiet_values: npt.ArrayLike, rate: float) -> float:
    """The smallest threshold whose alarm rate ``mean(values > t)`` does not exceed ``rate``."""
    values = np.sort(np.asarray(quiet_values, dtype=np.float64)[np.isfinite(quiet_values)])[::-1]
    if values.size == 0:
        return math.inf
    allowed = math.floor(rate * values.size + 1e-9)
    if allowed >= values.size:
        return -math.inf
    return float(values[allowed])


@dataclass(frozen=True)
class MethodScore:
    """How one method did on the evaluated sequences."""

    method: str
    confusion: npt.NDArray[np.int64]  # (3 true states, 3 levels)
    imminent_critical: float
    imminent_alarm: float
    damaged_critical: float
    spared: str
    quiet_false_alarm: float
    quiet_epochs: int
    lead_alarm: list[int | None]
    lead_critical: list[int | None]
    thresholds: dict[str, float] = field(default_factory=dict)

    def mean_lead(self, kind: str = "alarm") -> float:
        leads = self.lead_alarm if kind == "alarm" else self.lead_critical
        known = [x for x in leads if x is not None]
        return float(np.mean(known)) if known else math.nan

    def missed(self, kind: str = "alarm") -> int:
        leads = self.lead_alarm if kind == "alarm" else self.lead_critical
        return sum(x is None for x in leads)


@dataclass(frozen=True)
class Evaluation:
    """Scores of every method, and what they were computed on."""

    scores: dict[str, MethodScore]
    sequences: list[str]
    collapsing: list[str]
    quiet: list[str]
    collapse_epochs: list[int]
    states: list[npt.NDArray[np.int64]]
    levels: dict[str, list[npt.NDArray[np.int64]]]


def _lead(levels: npt.NDArray[np.int64], collapse: int, start: int, at_least: int) -> int | None:
    hit = np.nonzero(levels[start + 1 :] >= at_least)[0]
    return None if hit.size == 0 else int(collapse - (start + 1 + hit[0]))


def score(
    method: str,
    levels: Sequence[npt.NDArray[np.int64]],
    states: Sequence[npt.NDArray[np.int64]],
    sequences: Sequence[SiteSequence],
    collapses: Sequence[int | None],
    thresholds: dict[str, float] | None = None,
) -> MethodScore:
    """The scores of one method's levels."""
    confusion = np.zeros((3, 3), dtype=np.int64)
    for lv, st in zip(levels, states, strict=True):
        np.add.at(confusion, (st, lv), 1)
    imminent = [
        lv[st == labels.State.COLLAPSE_IMMINENT] for lv, st in zip(levels, states, strict=True)
    ]
    imminent_all = np.concatenate(imminent) if imminent else np.empty(0, dtype=np.int64)
    quiet_alarms = []
    lead_alarm: list[int | None] = []
    lead_critical: list[int | None] = []
    for lv, st, seq, c in zip(levels, states, sequences, collapses, strict=True):
        if np.all(st == labels.State.STABLE):
            keep = np.arange(len(lv)) != seq.reference_index
            quiet_alarms.append(lv[keep] >= 1)
        if c is not None:
            lead_alarm.append(_lead(lv, c, seq.reference_index, 1))
            lead_critical.append(_lead(lv, c, seq.reference_index, 2))
    quiet_all = np.concatenate(quiet_alarms) if quiet_alarms else np.empty(0, dtype=bool)
    damaged = [lv[st == labels.State.DAMAGED] for lv, st in zip(levels, states, strict=True)]
    damaged_all = np.concatenate(damaged) if damaged else np.empty(0, dtype=np.int64)
    # Blast sequences that never collapse: did the method keep them below CRITICAL?
    standing = [
        lv[np.arange(len(lv)) != seq.reference_index]
        for lv, st, seq, c in zip(levels, states, sequences, collapses, strict=True)
        if c is None and not np.all(st == labels.State.STABLE)
    ]
    spared = sum(int(np.all(lv < 2)) for lv in standing)
    return MethodScore(
        method=method,
        confusion=confusion,
        imminent_critical=float(np.mean(imminent_all >= 2)) if imminent_all.size else math.nan,
        imminent_alarm=float(np.mean(imminent_all >= 1)) if imminent_all.size else math.nan,
        damaged_critical=float(np.mean(damaged_all >= 2)) if damaged_all.size else math.nan,
        spared=f"{spared} of {len(standing)}",
        quiet_false_alarm=float(np.mean(quiet_all)) if quiet_all.size else math.nan,
        quiet_epochs=int(quiet_all.size),
        lead_alarm=lead_alarm,
        lead_critical=lead_critical,
        thresholds=dict(thresholds or {}),
    )


def evaluate_sequences(
    model: Any,
    sequences: Sequence[SiteSequence],
    settings: Any = None,
    candidates: dict[str, Any] | None = None,
) -> Evaluation:
    """Score the model and the baselines on labelled sequences.

    ``candidates`` are other models, by name, scored beside the shipped one
    as ``model_NAME`` and ``two_key_NAME`` (the two keys with that model in
    the topology key); the baselines stay calibrated on the shipped model.
    """
    states = [
        labels.states_from_truth(
            s.truth, opening_height=s.opening_height, reference=s.reference_index, source=s.source
        )
        for s in sequences
    ]
    collapses = [
        labels.collapse_from_truth(
            s.truth, opening_height=s.opening_height, reference=s.reference_index, source=s.source
        )
        for s in sequences
    ]
    quiet = [i for i, st in enumerate(states) if np.all(st == labels.State.STABLE)]
    levels: dict[str, list[npt.NDArray[np.int64]]] = {}
    levels["model"] = [model_levels(model, s) for s in sequences]
    scores = {"model": score("model", levels["model"], states, sequences, collapses)}

    stats = [displacement_statistic(s) for s in sequences]
    quiet_stats = np.concatenate(
        [np.delete(stats[i], sequences[i].reference_index) for i in quiet]
        if quiet
        else [np.empty(0)]
    )
    m = scores["model"]
    critical_rate = (
        float(
            np.mean(
                np.concatenate(
                    [np.delete(levels["model"][i], sequences[i].reference_index) for i in quiet]
                )
                >= 2
            )
        )
        if quiet
        else 0.0
    )
    warn_t = calibrate_threshold(quiet_stats, m.quiet_false_alarm if quiet else 0.0)
    crit_t = calibrate_threshold(quiet_stats, critical_rate)
    crit_t = max(crit_t, warn_t)
    damaged_stats = np.concatenate(
        [x[st == labels.State.DAMAGED] for x, st in zip(stats, states, strict=True)]
    )
    crit_d = max(calibrate_threshold(damaged_stats, m.damaged_critical), warn_t)
    if not math.isfinite(m.damaged_critical):
        crit_d = crit_t
    for name, crit in (("displacement", crit_t), ("displacement_damaged", crit_d)):
        levels[name] = displacement_levels(sequences, stats, warn_t, crit)
        thresholds = {"warning_sigmas": warn_t, "critical_sigmas": crit}
        scores[name] = score(name, levels[name], states, sequences, collapses, thresholds)
    levels["h1_fixed"] = [h1_fixed_levels(s) for s in sequences]
    scores["h1_fixed"] = score(
        "h1_fixed", levels["h1_fixed"], states, sequences, collapses, {"drop": STUDY_DROP}
    )
    levels["rules"] = [rules_levels(s, settings) for s in sequences]
    scores["rules"] = score("rules", levels["rules"], states, sequences, collapses)
    levels["movement"] = [rules_levels(s, settings, MOVEMENT) for s in sequences]
    scores["movement"] = score("movement", levels["movement"], states, sequences, collapses)
    levels["rules_and_model"] = [
        np.maximum(r, m) for r, m in zip(levels["rules"], levels["model"], strict=True)
    ]
    scores["rules_and_model"] = score(
        "rules_and_model", levels["rules_and_model"], states, sequences, collapses
    )
    # Two keys, as shipped: amber from either channel, red from the topology's.
    levels["two_key"] = [
        np.maximum(rm, mv)
        for rm, mv in zip(levels["rules_and_model"], levels["movement"], strict=True)
    ]
    scores["two_key"] = score("two_key", levels["two_key"], states, sequences, collapses)
    for name, candidate in (candidates or {}).items():
        own = [model_levels(candidate, s) for s in sequences]
        levels[f"model_{name}"] = own
        levels[f"two_key_{name}"] = [
            np.maximum(np.maximum(r, c), mv)
            for r, c, mv in zip(levels["rules"], own, levels["movement"], strict=True)
        ]
        for key in (f"model_{name}", f"two_key_{name}"):
            scores[key] = score(key, levels[key], states, sequences, collapses)
    if getattr(model, "gate", "none") != "none":
        import dataclasses

        ungated = dataclasses.replace(model, gate="none")
        levels["model_ungated"] = [model_levels(ungated, s) for s in sequences]
        scores["model_ungated"] = score(
            "model_ungated", levels["model_ungated"], states, sequences, collapses
        )
    collapsing = [i for i, c in enumerate(collapses) if c is not None]
    return Evaluation(
        scores=scores,
        sequences=[s.source for s in sequences],
        collapsing=[sequences[i].source for i in collapsing],
        quiet=[sequences[i].source for i in quiet],
        collapse_epochs=[int(collapses[i]) for i in collapsing],  # type: ignore[arg-type]
        states=states,
        levels=levels,
    )


# ---------------------------------------------------------------- output


def _pct(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{100 * x:.1f} %"


def _num(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.2f}"


def methods(ev: Evaluation) -> list[str]:
    """The methods scored, then the diagnostics present."""
    known = [m for m in (*METHODS, *DIAGNOSTICS) if m in ev.scores]
    return known + [m for m in ev.scores if m not in known]  # candidates last


def summary_table(ev: Evaluation) -> str:
    """One row per method (markdown)."""
    header = (
        "method",
        "imminent epochs CRITICAL",
        "imminent epochs any alarm",
        "quiet epochs with an alarm",
        "damaged epochs CRITICAL",
        "non-collapsing blast sequences never CRITICAL",
        "mean lead, first alarm (missed)",
        "mean lead, first CRITICAL (missed)",
    )
    rows = []
    for name in methods(ev):
        s = ev.scores[name]
        rows.append(
            (
                name,
                _pct(s.imminent_critical),
                _pct(s.imminent_alarm),
                f"{_pct(s.quiet_false_alarm)} of {s.quiet_epochs}",
                _pct(s.damaged_critical),
                s.spared,
                f"{_num(s.mean_lead('alarm'))} ({s.missed('alarm')})",
                f"{_num(s.mean_lead('critical'))} ({s.missed('critical')})",
            )
        )
    return markdown_table(header, rows)


def confusion_table(score: MethodScore) -> str:
    """True state (rows) against level (columns), markdown."""
    rows = [(state.label, *(int(c) for c in score.confusion[state])) for state in labels.State]
    return markdown_table(("true state \\ level", *_LEVEL_NAMES), rows)


def lead_table(ev: Evaluation) -> str:
    """Lead time (epochs) of every method on every collapsing sequence, markdown."""
    shown = methods(ev)
    header = ("sequence", "collapse epoch", *(f"{m} alarm / CRITICAL" for m in shown))
    rows = []
    for j, source in enumerate(ev.collapsing):
        cells = []
        for m in shown:
            s = ev.scores[m]
            a, c = s.lead_alarm[j], s.lead_critical[j]
            cells.append(f"{'-' if a is None else a} / {'-' if c is None else c}")
        rows.append((source.rsplit("/", 1)[-1], ev.collapse_epochs[j], *cells))
    return markdown_table(header, rows)


def to_dict(ev: Evaluation) -> dict[str, Any]:
    """Plain data (for ``--json``)."""
    out: dict[str, Any] = {"sequences": len(ev.sequences), "collapsing": len(ev.collapsing)}
    out["quiet"] = len(ev.quiet)
    out["methods"] = {}
    for name, s in ev.scores.items():
        out["methods"][name] = {
            "imminent_critical": s.imminent_critical,
            "imminent_alarm": s.imminent_alarm,
            "damaged_critical": s.damaged_critical,
            "non_collapsing_spared": s.spared,
            "quiet_false_alarm": s.quiet_false_alarm,
            "quiet_epochs": s.quiet_epochs,
            "mean_lead_alarm": s.mean_lead("alarm"),
            "mean_lead_critical": s.mean_lead("critical"),
            "lead_alarm": s.lead_alarm,
            "lead_critical": s.lead_critical,
            "confusion": s.confusion.tolist(),
            "thresholds": s.thresholds,
        }
    return out


@own_style
def plot_lead_times(ev: Evaluation, path: str) -> None:
    """Lead time of every method on every collapsing sequence (first alarm, first CRITICAL)."""
    plt = pyplot()

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    for ax, kind in zip(axes, ("alarm", "critical"), strict=True):
        for i, m in enumerate(METHODS):
            s = ev.scores[m]
            leads = s.lead_alarm if kind == "alarm" else s.lead_critical
            known = [x for x in leads if x is not None]
            jitter = np.linspace(-0.15, 0.15, max(len(known), 1))[: len(known)]
            ax.scatter(np.full(len(known), i) + jitter, known, s=18, alpha=0.7)
            if known:
                ax.hlines(np.mean(known), i - 0.3, i + 0.3, colors="k")
    low, high = axes[0].get_ylim()  # shared, once both panels have their data
    axes[0].set_ylim(low - 0.1 * (high - low), high)  # room for the labels below the data
    for ax, kind in zip(axes, ("alarm", "critical"), strict=True):
        for i, m in enumerate(METHODS):
            ax.text(
                i,
                low - 0.09 * (high - low),
                f"missed {ev.scores[m].missed(kind)}",
                ha="center",
                va="bottom",
                fontsize=8,
            )
        ax.axhline(0, color="grey", lw=0.8, ls="--")
        ax.set_xticks(range(len(METHODS)), [m.replace("_", "\n") for m in METHODS], fontsize=8)
        ax.set_title(f"first {'WARNING or CRITICAL' if kind == 'alarm' else 'CRITICAL'}")
    axes[0].set_ylabel("lead time (epochs before collapse)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


@own_style
def plot_lead_specificity(ev: Evaluation, path: str) -> None:
    """Each method's mean lead to the first CRITICAL against its share of damaged epochs at
    CRITICAL: up and to the left dominates (earlier red, less over-escalation)."""
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(7.5, 5))
    points: dict[tuple[float, float], list[str]] = {}
    for name in methods(ev):
        s = ev.scores[name]
        lead, damaged = s.mean_lead("critical"), s.damaged_critical
        if not (math.isfinite(lead) and math.isfinite(damaged)):
            continue
        missed = s.missed("critical")
        # Methods that land on one point (two_key and rules_and_model share their
        # CRITICALs) get one label, not two printed over each other.
        key = (round(100 * damaged, 1), round(lead, 2))
        points.setdefault(key, []).append(name if not missed else f"{name} (missed {missed})")
    markers = "osD^vP*Xh"
    for k, ((x, y), names) in enumerate(sorted(points.items())):
        # A legend, not labels by the points: several methods sit close together.
        ax.scatter([x], [y], s=50, marker=markers[k % len(markers)], label=" = ".join(names))
    ax.legend(fontsize=8, loc="upper left")
    ax.set_xlabel("damaged epochs given CRITICAL (%)")
    ax.set_ylabel("mean lead to the first CRITICAL (epochs)")
    ax.axhline(0, color="grey", lw=0.8, ls="--")
    ax.set_title("lead against specificity (held-out campaign)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------- forecasts of red

#: The forecast methods scored (:mod:`gprwarn.site.forecast`), the shipped one first, and
#: ``next_survey``, a baseline no site is given: red at the next survey, whatever the history.
FORECAST_METHODS = ("combination", "lssvm", "inverse_velocity", "naive", "next_survey")
#: The methods a forecast carries (``combination``, the earlier of the first two, is not).
METHODS_FORECAST = ("lssvm", "inverse_velocity", "naive")
#: The name of the shipped answer (``critical_in``) among them.
SHIPPED_FORECAST = SHIPPED


@dataclass(frozen=True)
class ForecastScore:
    """How one method forecast the epoch of the first CRITICAL.

    A forecast is made at every epoch of a collapsing sequence from its first
    WARNING up to the epoch before its first CRITICAL (the shipped level,
    ``two_key``), from the history up to that epoch alone. A forecast with no
    number within the horizon counts as red one epoch beyond it (the least
    it can have meant): its error is at least that, and it is safe only when
    red did come later than the horizon. The same forecasts are made at the
    WARNING epochs of the sequences that did not collapse: a number there is a
    red forecast for rock that stayed standing.

    Attributes
    ----------
    forecasts
        Forecasts scored (epochs).
    answered
        Of them, those with a number within the horizon.
    mae
        Mean absolute error of the forecast epoch of red, in epochs.
    mae_answered
        The same over the answered forecasts only.
    safe
        Share of forecasts that put red no later than it came.
    warned
        Sequences in which the method forecast red (a number) at some epoch
        before red, of ``sequences``.
    sequences
        Collapsing sequences with a first CRITICAL (after the reference).
    standing
        Forecasts made at the WARNING epochs of sequences that did not collapse.
    false_red
        Of them, those with a number within the horizon.
    """

    method: str
    forecasts: int
    answered: int
    mae: float
    mae_answered: float
    safe: float
    warned: int
    sequences: int
    errors: list[int] = field(default_factory=list)
    standing: int = 0
    false_red: int = 0


def forecast_scores(
    model: Any,
    sequences: Sequence[SiteSequence],
    levels: Sequence[npt.NDArray[np.int64]],
    *,
    steps: int = 5,
    settings: Any = None,
) -> dict[str, ForecastScore]:
    """Score each forecast method on the collapsing sequences (:class:`ForecastScore`).

    ``levels`` are the shipped levels of every sequence (``two_key``); the
    collapsing sequences are those :func:`gprwarn.learn.labels.collapse_from_truth`
    finds a collapse in. The forecasts judge predicted epochs by the rules a site made by
    ``gprwarn ingest`` has: the core's and ``model``'s.
    """
    from gprwarn.core import Level, WarningSettings, build_rules
    from gprwarn.learn.rule import LearnedRule
    from gprwarn.site.forecast import forecast_history

    rules = [*build_rules(settings or WarningSettings()), LearnedRule(model)]
    # per method: (error in epochs, safe, answered) of every forecast
    scored: dict[str, list[tuple[int, bool, bool]]] = {m: [] for m in FORECAST_METHODS}
    warned = dict.fromkeys(FORECAST_METHODS, 0)
    false_red = dict.fromkeys(FORECAST_METHODS, 0)
    n_sequences = n_standing = 0

    def numbers_at(seq: SiteSequence, lv: npt.NDArray[np.int64], t: int) -> dict[str, int | None]:
        f = forecast_history(
            seq.reference,
            seq.observations[: t + 1],
            rules,
            level_now=Level(int(lv[t])),
            steps=steps,
        )
        said = f["methods"]  # empty with too few epochs: no number from any method
        numbers = {
            m: _within(said[m]["critical_in"] if m in said else None, steps)
            for m in METHODS_FORECAST
        }
        both = [n for m in ("lssvm", "inverse_velocity") if (n := numbers[m]) is not None]
        numbers["combination"] = min(both, default=None)
        numbers["next_survey"] = 1
        return numbers

    for seq, lv in zip(sequences, levels, strict=True):
        collapse = labels.collapse_from_truth(
            seq.truth,
            opening_height=seq.opening_height,
            reference=seq.reference_index,
            source=seq.source,
        )
        after = np.arange(len(lv)) > seq.reference_index
        if collapse is None:
            for amber in np.flatnonzero(after & (lv == 1)).tolist():
                n_standing += 1
                for m, n in numbers_at(seq, lv, amber).items():
                    false_red[m] += n is not None
            continue
        red = np.flatnonzero(after & (lv >= 2))
        if red.size == 0:
            continue
        n_sequences += 1
        actual = int(red[0])
        first_amber = int(np.flatnonzero(after & (lv >= 1))[0])
        seen = dict.fromkeys(FORECAST_METHODS, False)
        for t in range(first_amber, actual):
            numbers = numbers_at(seq, lv, t)
            for m in FORECAST_METHODS:
                n = numbers[m]
                predicted = t + (steps + 1 if n is None else int(n))
                scored[m].append((abs(predicted - actual), predicted <= actual, n is not None))
                seen[m] |= n is not None
        for m in FORECAST_METHODS:
            warned[m] += seen[m]
    out = {}
    for m in FORECAST_METHODS:
        errors = [e for e, _, _ in scored[m]]
        numbered = [e for e, _, a in scored[m] if a]
        out[m] = ForecastScore(
            method=m,
            forecasts=len(errors),
            answered=len(numbered),
            mae=float(np.mean(errors)) if errors else math.nan,
            mae_answered=float(np.mean(numbered)) if numbered else math.nan,
            safe=float(np.mean([s for _, s, _ in scored[m]])) if errors else math.nan,
            warned=warned[m],
            sequences=n_sequences,
            errors=errors,
            standing=n_standing,
            false_red=false_red[m],
        )
    return out


def _within(n: int | None, steps: int) -> int | None:
    return n if n is not None and 0 <= n <= steps else None


def forecast_table(scores: dict[str, ForecastScore]) -> str:
    """One row per forecast method (markdown)."""
    header = (
        "method",
        "forecasts (with a number)",
        "MAE, epochs",
        "MAE of those with a number",
        "safe (red no later than it came)",
        "sequences warned of red before it came",
        "red forecast for rock left standing",
    )
    rows = [
        (
            m,
            f"{s.forecasts} ({s.answered})",
            _num(s.mae),
            _num(s.mae_answered),
            _pct(s.safe),
            f"{s.warned} of {s.sequences}",
            f"{s.false_red} of {s.standing}",
        )
        for m, s in scores.items()
    ]
    return markdown_table(header, rows)
