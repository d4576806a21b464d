"""Evaluate the default model on a held-out campaign; write docs/EVALUATION.md and its plot.

    python scripts/evaluate.py --jobs 2

Held out: another campaign seed AND the odd bins of every parameter range
(the default model trained on the even ones), see ``synth/campaign.py``.
The campaign is resumable (``--campaign``). Everything in the document is
computed in this run from the files; nothing is typed in by hand.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from gprwarn.formatting import markdown_table

if TYPE_CHECKING:
    from gprwarn.survey import Survey

ROOT = Path(__file__).resolve().parent.parent

#: The held-out campaign: its own seed, the test bins of every range, longer quiet sites.
CAMPAIGN = {
    "sequences": 48,
    "seed": 7331,
    "blasts": 10,
    "quiet_fraction": 0.5,
    "quiet_epochs": 30,
    "split": "test",
}

#: The same sites at the study's resolution (``preset="default"``: disks of 0.55-0.70 m,
#: K0 1.0-2.0): the held-out plan's seed and bins, so its blast sequences share every
#: other parameter with the held-out campaign's first ones (synth/campaign.py).
DEFAULT_PRESET_CAMPAIGN = {
    "sequences": 16,
    "seed": CAMPAIGN["seed"],
    "blasts": CAMPAIGN["blasts"],
    "quiet_fraction": 0.25,
    "quiet_epochs": CAMPAIGN["quiet_epochs"],
    "split": "test",
    "preset": "default",
}

#: The two-key issue's targets (#14).
TARGET_DAMAGED_CRITICAL = 0.10
TARGET_CRITICAL_LEAD = 1.0
#: The crown displacement (m) before which every collapsing sequence must be CRITICAL.
CROWN_LIMIT = 1.0
#: Frame-error campaign: seed of the errors (one stream per file, from its name).
FRAME_SEED = 14

#: Untracked copies of the held-out files (issue #20): seed of the slot shuffles.
UNTRACKED_SEED = 20
#: Issue #20's targets: quiet epochs alarmed, collapse-imminent epochs CRITICAL, and how
#: far the mean lead to the first alarm may fall behind the tracked topology key's.
TARGET_UNTRACKED_QUIET_ALARMS = 0
TARGET_UNTRACKED_CRITICAL = 0.90
TARGET_UNTRACKED_LEAD_GAP = 0.5
#: The forecast issue's targets (#15), for the shipped method.
TARGET_FORECAST_MAE = 1.0
TARGET_FORECAST_SAFE = 0.8
#: Epochs ahead the forecasts look (what ingest stores).
FORECAST_STEPS = 5

#: The issue's targets.
TARGET_DETECTION = 0.95
TARGET_FALSE_ALARM = 0.01
TARGET_LEAD_GAIN = 1.0


#: The name of the candidate model's rows (``--candidate``).
CANDIDATE = "inputs_v2"


def candidate_text(result: object, model: object, candidate: object, path: Path) -> list[str]:
    """The section on the candidate model that reads the movement inputs too (none without it)."""
    if candidate is None:
        return []
    s = result.scores  # type: ignore[attr-defined]
    base, cand = s["two_key"], s[f"two_key_{CANDIDATE}"]
    mine = model.info  # type: ignore[attr-defined]
    theirs = candidate.info  # type: ignore[attr-defined]
    shown = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path

    def row(name: str, x: object) -> list[str]:
        return [
            name,
            _fmt(x.imminent_critical * 100),  # type: ignore[attr-defined]
            _fmt(x.damaged_critical * 100),  # type: ignore[attr-defined]
            _fmt(x.quiet_false_alarm * 100),  # type: ignore[attr-defined]
            _fmt(x.mean_lead("alarm")),  # type: ignore[attr-defined]
            _fmt(x.mean_lead("critical")),  # type: ignore[attr-defined]
        ]

    table = markdown_table(
        ["method", "imminent CRITICAL %", "damaged CRITICAL %", "quiet alarmed %",
         "lead, first alarm", "lead, first CRITICAL"],
        [row("model alone, shipped (topology inputs)", s["model"]),
         row("model alone, candidate (topology and movement inputs)", s[f"model_{CANDIDATE}"]),
         row("two keys with the shipped model", base),
         row("two keys with the candidate", cand)],
    )  # fmt: skip
    counts = [
        (cand.imminent_critical, base.imminent_critical),
        (base.damaged_critical, cand.damaged_critical),  # fewer is better
        (cand.mean_lead("critical"), base.mean_lead("critical")),
    ]
    if all(a == b for a, b in counts):
        said = (
            "The two keys give the same on every count with either model: the movement "
            "inputs change what the model alone says, not what the two keys say (the "
            "rules already give CRITICAL where either model does). CRITICAL stays with "
            "the topology key, as the two-key design asks unless a combination is shown better."
        )
    elif all(a >= b for a, b in counts):
        said = (
            "The candidate is at least as good on every count and better on one: a "
            "combination shown better."
        )
    else:
        said = (
            "The candidate is not better on every count (a trade, not a gain), so CRITICAL "
            "stays with the topology key, as the two-key design asks unless a combination "
            "is shown better."
        )
    return [
        "## Model inputs: topology alone, or with the movement channel",
        "",
        f"The candidate `{shown}` reads the movement channel's convergence and largest "
        "block displacement as well (input version 2, `gprwarn.learn.inputs`), trained like "
        "the shipped model (`python scripts/build_default_model.py --input-version 2 --out "
        f"{shown}`). On the training campaign, folds of whole sequences: error "
        f"{_fmt(theirs.get('grouped_error'))} against the shipped model's "
        f"{_fmt(mine.get('grouped_error'))}. Held out, in the two keys (the rows "
        f"`model_{CANDIDATE}` and `two_key_{CANDIDATE}` of the table below):",
        "",
        table,
        "",
        said,
        "",
    ]


def _selection(info: dict) -> str:
    """How the model's hyperparameters were chosen, and the other selector's point beside."""
    from gprwarn.learn.model import OPERATING_FOLDS

    grouped, loo = info.get("grouped_point"), info.get("loo_point")
    if not grouped or not loo:  # a model trained before the grouped selection
        return f"leave-one-out error {_fmt(info.get('loo_error'))}."
    return (
        f"chosen on {OPERATING_FOLDS} folds of whole training sequences (`gprwarn.lssvm.cv."
        f"grouped_cv_errors`): error {_fmt(grouped['grouped_error'])} there, leave-one-out "
        f"error {_fmt(grouped['loo_error'])}. The closed-form leave-one-out selector would "
        f"have chosen gamma {_fmt(loo['gamma'])}, sigma {_fmt(loo['sigma'])}: leave-one-out "
        f"error {_fmt(loo['loo_error'])}, but {_fmt(loo['grouped_error'])} on the same "
        "folds (the epochs of one sequence are alike, and leave-one-out lets them leak)."
    )


def _fmt(x: float | None) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:g}" if isinstance(x, int) else f"{x:.3g}"


def verdict(ev: object) -> list[str]:
    """Plain sentences on each target, from the numbers."""
    s = ev.scores  # type: ignore[attr-defined]
    m, d = s["model"], s["displacement"]
    lines = []
    det = m.imminent_critical
    lines.append(
        f"- Collapse-imminent epochs given CRITICAL by the model: {100 * det:.1f} % "
        f"(target >= {100 * TARGET_DETECTION:.0f} %): "
        f"**{'met' if det >= TARGET_DETECTION else 'not met'}**. Any alarm: "
        f"{100 * m.imminent_alarm:.1f} %."
    )
    fa = m.quiet_false_alarm
    alarms = round(fa * m.quiet_epochs) if math.isfinite(fa) else 0
    lines.append(
        f"- Quiet epochs with a model alarm: {100 * fa:.2f} % ({alarms} of {m.quiet_epochs}) "
        f"(target <= {100 * TARGET_FALSE_ALARM:.0f} %): "
        f"**{'met' if fa <= TARGET_FALSE_ALARM else 'not met'}**."
    )
    u = s.get("model_ungated")
    if u is not None:
        lines.append(
            f"- Without its gate the same classifier alarms on {100 * u.quiet_false_alarm:.2f} % "
            f"of the quiet epochs and gives CRITICAL to {100 * u.imminent_critical:.1f} % of "
            "the collapse-imminent ones: the gate removes the false alarms"
            + (
                " and costs no detection."
                if u.imminent_critical <= m.imminent_critical + 1e-12
                else f" and costs {100 * (u.imminent_critical - m.imminent_critical):.1f} "
                "points of detection."
            )
        )
    for kind, label in (("alarm", "first alarm"), ("critical", "first CRITICAL")):
        gain = m.mean_lead(kind) - d.mean_lead(kind)
        ok = math.isfinite(gain) and gain >= TARGET_LEAD_GAIN
        lines.append(
            f"- Mean lead time, {label}: model {_fmt(m.mean_lead(kind))} epochs "
            f"(missed {m.missed(kind)}), displacement alarm at the same false-alarm rate "
            f"{_fmt(d.mean_lead(kind))} (missed {d.missed(kind)}); gain {_fmt(gain)} epochs "
            f"(target >= {TARGET_LEAD_GAIN:g}): **{'met' if ok else 'not met'}**."
        )
    both = s.get("two_key")
    if both is not None:
        lines.append(
            "- As shipped (two keys: the worst of the rules, the model and the movement key, "
            "the level `gprwarn ingest` stores): "
            f"{100 * both.imminent_critical:.1f} % of collapse-imminent epochs "
            f"CRITICAL, {100 * both.quiet_false_alarm:.2f} % of quiet epochs alarmed, mean "
            f"lead {_fmt(both.mean_lead('alarm'))} epochs to the first alarm (missed "
            f"{both.missed('alarm')}) and {_fmt(both.mean_lead('critical'))} to the first "
            f"CRITICAL (missed {both.missed('critical')}), against the displacement "
            f"alarm's {_fmt(d.mean_lead('alarm'))} and {_fmt(d.mean_lead('critical'))}."
        )
    dd = s["displacement_damaged"]
    lines.append(
        f"- Damaged epochs (blasted rock not yet collapse-imminent) escalated to CRITICAL: model "
        f"{100 * m.damaged_critical:.1f} %, displacement alarm {100 * d.damaged_critical:.1f} %. "
        f"Made as reluctant as the model (`displacement_damaged`), the displacement alarm's "
        f"mean lead to the first CRITICAL is {_fmt(dd.mean_lead('critical'))} epochs "
        f"(missed {dd.missed('critical')}) against the model's "
        f"{_fmt(m.mean_lead('critical'))}, with {100 * dd.quiet_false_alarm:.1f} % quiet "
        "epochs alarmed."
    )
    leads_m, leads_d = m.lead_critical, d.lead_critical
    better = sum(
        a is not None and (b is None or a > b) for a, b in zip(leads_m, leads_d, strict=True)
    )
    worse = sum(
        b is not None and (a is None or a < b) for a, b in zip(leads_m, leads_d, strict=True)
    )
    same = len(leads_m) - better - worse
    lines.append(
        f"- Per collapsing sequence (first CRITICAL): the model warned earlier than the "
        f"displacement alarm on {better}, later on {worse}, at the same epoch on {same}."
    )
    gain = m.mean_lead("critical") - d.mean_lead("critical")
    if not (math.isfinite(gain) and gain >= TARGET_LEAD_GAIN):
        lines.append(
            "- **On these sequences the topology does not buy a lead of one epoch over a "
            "plain displacement alarm.** The table of sequences below shows where each "
            "method first warned."
        )
    return lines


def _first(levels: object, at_least: int, start: int) -> int | None:
    import numpy as np

    hits = np.nonzero(np.asarray(levels)[start + 1 :] >= at_least)[0]
    return None if hits.size == 0 else int(hits[0]) + start + 1


def late_reasons(ev: object, late: list[str], by_source: dict) -> list[str]:
    """Why the movement key stayed quiet where the displacement alarm went off, per sequence.

    ``late`` are the sequences' sources. The displacement alarm's threshold is the
    largest value its statistic takes on the held-out quiet epochs themselves (their
    false-alarm rate is 0); the movement key's limit comes from the noise model alone.
    So the sentence gives the movement key's largest-block z at that epoch, its limit,
    and how often noise alone would exceed that z: the false-alarm rate an a-priori
    limit low enough to catch it would have.
    """
    from scipy import special

    from gprwarn.movement import FALSE_ALARM_P, REGION_BLOCKS

    s = ev.scores  # type: ignore[attr-defined]
    threshold = s["displacement"].thresholds.get("warning_sigmas", math.nan)
    index = {src: i for i, src in enumerate(ev.sequences)}  # type: ignore[attr-defined]
    out = []
    for src in late:
        i, seq, name = index[src], by_source[src], Path(src).stem
        t = _first(ev.levels["displacement"][i], 1, seq.reference_index)  # type: ignore[attr-defined]
        if t is None:
            continue
        moved = seq.observations[t].movement
        z, limit = moved.get("move_max_z", math.nan), moved.get("move_max_z_limit", math.nan)
        if not (math.isfinite(z) and math.isfinite(limit)):
            continue
        dims = seq.region_positions.shape[2]
        k = int(moved.get("move_blocks", REGION_BLOCKS))
        per_block = float(special.gammaincc(dims / 2.0, z * z / 2.0))
        once_in = 1.0 / -math.expm1(k * math.log1p(-per_block))
        out.append(
            f"{name}, epoch {t}: the displacement alarm's statistic passed its threshold "
            f"({threshold:.2f}, the largest value of the quiet epochs here); the movement "
            f"key's largest block was {z:.2f} sigma after registration, under its limit "
            f"{limit:.2f} (noise alone exceeds it once in {1 / FALSE_ALARM_P:,.0f} epochs). "
            f"A limit low enough to catch it is one that noise alone exceeds once in "
            f"{once_in:,.0f} epochs of a site."
        )
    return out


def two_key_text(ev: object, sequences: list) -> list[str]:
    """The two-key warning against the displacement alarm, target by target, in sentences."""
    import numpy as np

    s = ev.scores  # type: ignore[attr-defined]
    two, disp = s["two_key"], s["displacement"]
    index = {src: i for i, src in enumerate(ev.sequences)}  # type: ignore[attr-defined]
    by_source = {q.source: q for q in sequences}
    earlier = later = same = 0
    late_sources = []
    for j, src in enumerate(ev.collapsing):  # type: ignore[attr-defined]
        a, b = two.lead_alarm[j], disp.lead_alarm[j]
        if a is not None and (b is None or a > b):
            earlier += 1
        elif b is not None and (a is None or a < b):
            later += 1
            late_sources.append(src)
        else:
            same += 1
    n = len(ev.collapsing)  # type: ignore[attr-defined]
    never_later = later == 0 and two.quiet_false_alarm <= disp.quiet_false_alarm
    lines = [
        f"- First alarm (WARNING or CRITICAL), two keys against the displacement alarm at "
        f"its false-alarm rate: earlier on {earlier}, the same epoch on {same}, later on "
        f"{later} of {n} collapsing sequences"
        + (f" ({', '.join(Path(src).stem for src in late_sources)})" if late_sources else "")
        + f"; quiet epochs alarmed {100 * two.quiet_false_alarm:.2f} % against "
        f"{100 * disp.quiet_false_alarm:.2f} %. Never later: "
        f"**{'met' if never_later else 'not met'}**"
        f"; earlier on a quarter: **{'met' if earlier >= n / 4 else 'not met'}**.",
    ]
    lines += [f"  {why}" for why in late_reasons(ev, late_sources, by_source)]
    crown_ok, crown_total = 0, 0
    for src in ev.collapsing:  # type: ignore[attr-defined]
        seq = by_source[src]
        crown = seq.truth.get("truth_crown_displacement")
        if crown is None:
            continue
        crown = np.asarray(crown) - crown[seq.reference_index]
        past = np.nonzero(crown >= CROWN_LIMIT)[0]
        first = _first(ev.levels["two_key"][index[src]], 2, seq.reference_index)  # type: ignore[attr-defined]
        crown_total += 1
        crown_ok += first is not None and (past.size == 0 or first < past[0])
    checks = [
        ("collapse-imminent epochs CRITICAL", two.imminent_critical, ">=", TARGET_DETECTION),
        ("damaged epochs CRITICAL", two.damaged_critical, "<=", TARGET_DAMAGED_CRITICAL),
        ("quiet epochs alarmed (any level)", two.quiet_false_alarm, "<=", 0.0),
    ]
    for label, value, op, target in checks:
        ok = value >= target if op == ">=" else value <= target
        lines.append(
            f"- Two keys, {label}: {100 * value:.1f} % (target {op} {100 * target:g} %): "
            f"**{'met' if ok else 'not met'}**."
        )
    lead = two.mean_lead("critical")
    lines.append(
        f"- Two keys, mean lead to the first CRITICAL: {_fmt(lead)} epochs (missed "
        f"{two.missed('critical')}; target >= {TARGET_CRITICAL_LEAD:g}): "
        f"**{'met' if math.isfinite(lead) and lead >= TARGET_CRITICAL_LEAD else 'not met'}**. "
        f"CRITICAL before the crown has moved {CROWN_LIMIT:g} m: {crown_ok} of {crown_total} "
        f"collapsing sequences: **{'met' if crown_ok == crown_total else 'not met'}**."
    )
    return lines


def forecast_text(test: dict, train: dict | None) -> list[str]:
    """The forecasts-of-red section: the held-out table, the training one, the verdict."""
    from gprwarn.learn import evaluate as ev

    shipped = test[ev.SHIPPED_FORECAST]
    lines = [
        "At every epoch of every collapsing sequence from its first WARNING up to the "
        "epoch before its first CRITICAL (the shipped level, `two_key`), the site's "
        "forecast (`gprwarn.site.forecast`, what ingest stores, "
        f"{FORECAST_STEPS} epochs ahead) from the history up to that epoch alone: the "
        "forecast epoch of the first CRITICAL against the one that came. The shipped "
        f"method (`critical_in`) is `{ev.SHIPPED_FORECAST}`, the smallest MAE on the "
        "training campaign (below); it cannot beat itself. Methods: "
        "`lssvm` (the features forecast by `FeatureForecaster`, judged by the site's own "
        "rules and model), `inverse_velocity` (Fukuzono's linear 1/v on the ring's "
        "convergence, refused within noise or without acceleration), `combination` (the "
        "earlier of the two where both give a number, else the one that does) and "
        "`naive` (every feature carried on by its last change, "
        "judged by the same rules); and `next_survey`, a baseline no site is given: red "
        "at the next survey, whatever the history, to show what these errors reward "
        "where red mostly follows amber within a survey or two. A forecast without a "
        "number within the horizon "
        f"counts as red {FORECAST_STEPS + 1} epochs ahead (its error is at least that), "
        "safe only when red came later. Warned: the sequences in which the method put a "
        "number on red at an epoch before red came, of those with a first CRITICAL. "
        "Red forecast for rock left standing: the same forecasts at every WARNING epoch "
        "of the sequences that did not collapse, those that put a number on red. "
        "The LS-SVM needs 6 epochs of history and 9 to continue a trend (below that it "
        "keeps the features as they are, docs/LSSVM.md), and red mostly comes within a "
        "few epochs of amber, early in a sequence: it rarely has the epochs to answer; "
        "inverse "
        "velocity rarely sees 3 accelerating velocities beyond their noise before red.",
        "",
        "Held-out campaign:",
        "",
        ev.forecast_table(test),
        "",
    ]
    if train is not None:
        lines += [
            "Training campaign (`build/campaigns/train`; where the shipped method was "
            "chosen, before the held-out campaign was looked at):",
            "",
            ev.forecast_table(train),
            "",
        ]
    beats = [
        m
        for m in ("inverse_velocity", "naive")
        if m == ev.SHIPPED_FORECAST or not shipped.mae < test[m].mae  # NaN never beats
    ]
    checks = [
        (
            f"MAE <= {TARGET_FORECAST_MAE:g} epoch",
            shipped.mae <= TARGET_FORECAST_MAE,
            f"{shipped.mae:.2f}",
        ),
        (
            f">= {100 * TARGET_FORECAST_SAFE:g} % safe forecasts",
            shipped.safe >= TARGET_FORECAST_SAFE,
            f"{100 * shipped.safe:.1f} %",
        ),
        (
            "lower MAE than inverse velocity and naive",
            not beats,
            f"{shipped.mae:.2f} against {test['inverse_velocity'].mae:.2f} and "
            f"{test['naive'].mae:.2f}",
        ),
    ]
    lines += [
        f"Shipped (`{ev.SHIPPED_FORECAST}`) against the targets, held out:",
        "",
        *(f"- {name}: {'met' if ok else '**not met**'} ({value})" for name, ok, value in checks),
    ]
    base = test["next_survey"]
    best = min((m for m in test if m != "next_survey"), key=lambda m: test[m].mae)
    if base.mae < test[best].mae:
        lines += [
            "",
            f"The next-survey baseline's MAE ({base.mae:.2f}, {100 * base.safe:.0f} % safe) "
            f"is below every method's (the best, `{best}`, {test[best].mae:.2f}): red follows "
            "amber so closely on these sequences that saying 'red at the next survey' at "
            "every WARNING scores best on these errors, at the price of a red forecast at "
            f"every WARNING epoch of rock left standing ({base.false_red} of "
            f"{base.standing}). It is not shipped: a forecast that says the same whatever "
            "the site does tells an engineer nothing the level does not.",
        ]
    return lines


def _derived_files(
    campaign: Path, out: Path, seed: int, change: Callable[[Survey, int], Survey]
) -> list[str]:
    """The campaign's files changed by ``change``, written once into ``out``.

    Each file gets its own stream, ``seed`` plus the CRC of its name, so a
    file's copy does not depend on which others exist.
    """
    import zlib

    from gprwarn.survey import read_survey, write_survey

    out.mkdir(parents=True, exist_ok=True)
    files = []
    for path in sorted(campaign.glob("*.nc")):
        target = out / path.name
        if not target.exists():
            write_survey(change(read_survey(path), seed + zlib.crc32(path.stem.encode())), target)
        files.append(str(target))
    return files


def frame_error_files(campaign: Path, out: Path) -> list[str]:
    """The campaign's files with survey-frame errors (synth.frame), written once into ``out``."""
    from synth.frame import with_frame_errors

    return _derived_files(campaign, out, FRAME_SEED, lambda s, seed: with_frame_errors(s, seed)[0])


def untracked_files(campaign: Path, out: Path, seed: int = UNTRACKED_SEED) -> list[str]:
    """The campaign's files without block identities (synth.untracked), written into ``out``."""
    from synth.untracked import without_identities

    return _derived_files(campaign, out, seed, without_identities)


def untracked_scores(model: object, sequences: list) -> dict[str, object]:
    """Scores on untracked sites: the rules alone, the untracked model, and both (as shipped)."""
    from gprwarn.learn import evaluate as ev

    scores = ev.evaluate_sequences(model, sequences).scores
    return {name: scores[name] for name in ("rules", "model", "rules_and_model")}


def untracked_text(tracked: object, untracked: dict[str, object], seconds: float) -> list[str]:
    """Tracked against untracked, side by side, and issue #20's targets in sentences."""
    s = tracked.scores  # type: ignore[attr-defined]
    topo, shipped, disp = s["rules_and_model"], s["two_key"], s["displacement"]

    def quiet(m: object) -> str:
        rate = m.quiet_false_alarm  # type: ignore[attr-defined]
        n = m.quiet_epochs  # type: ignore[attr-defined]
        return f"{round(rate * n) if math.isfinite(rate) else 0} of {n}"

    def lead(m: object) -> str:
        return f"{_fmt(m.mean_lead('alarm'))} (missed {m.missed('alarm')})"  # type: ignore[attr-defined]

    def crit(m: object) -> str:
        return f"{100 * m.imminent_critical:.1f} %"  # type: ignore[attr-defined]

    def damaged(m: object) -> str:
        return f"{100 * m.damaged_critical:.1f} %"  # type: ignore[attr-defined]

    def row(name: str, m: object) -> tuple[str, ...]:
        return (name, quiet(m), crit(m), damaged(m), lead(m))

    u = untracked["rules_and_model"]
    na = ("not applicable",) * 4
    rows = [
        row("tracked: topology key (rules and model)", topo),
        row("tracked: two keys, as shipped", shipped),
        row("tracked: displacement alarm", disp),
        row("untracked: rules and the untracked model, as shipped", u),
        row("untracked: rules alone (`--model none`)", untracked["rules"]),
        row("untracked: the untracked model alone", untracked["model"]),
        ("untracked: displacement alarm", *na),
        ("untracked: movement key", *na),
    ]
    fa = u.quiet_false_alarm  # type: ignore[attr-defined]
    alarms = round(fa * u.quiet_epochs) if math.isfinite(fa) else 0  # type: ignore[attr-defined]
    gap = u.mean_lead("alarm") - topo.mean_lead("alarm")  # type: ignore[attr-defined]
    rate = u.imminent_critical  # type: ignore[attr-defined]
    met = {True: "met", False: "not met"}
    return [
        markdown_table(
            (
                "method",
                "quiet epochs alarmed",
                "collapse-imminent epochs CRITICAL",
                "damaged epochs CRITICAL",
                "mean lead to the first alarm, epochs",
            ),
            rows,
        ),
        "",
        f"- Untracked as shipped, quiet epochs alarmed: {alarms} of {u.quiet_epochs} (target "  # type: ignore[attr-defined]
        f"{TARGET_UNTRACKED_QUIET_ALARMS}): "
        f"**{met[alarms <= TARGET_UNTRACKED_QUIET_ALARMS]}**.",
        f"- Untracked as shipped, collapse-imminent epochs CRITICAL: {100 * rate:.1f} % "
        f"(target >= {100 * TARGET_UNTRACKED_CRITICAL:.0f} %): "
        f"**{met[rate >= TARGET_UNTRACKED_CRITICAL]}**.",
        f"- Untracked mean lead to the first alarm minus the tracked topology key's: "
        f"{_fmt(gap)} epochs (target within {TARGET_UNTRACKED_LEAD_GAP:g}): "
        f"**{met[math.isfinite(gap) and abs(gap) <= TARGET_UNTRACKED_LEAD_GAP]}**.",
        f"- Untracked copies made and scored in {seconds:.0f} s.",
    ]


def untracked_section(
    campaign: Path, tracked: object, jobs: int, scheduler: str | None
) -> list[str]:
    """Issue #20's section: the held-out files without block identities, against tracked."""
    from gprwarn.learn.predict import read_model
    from gprwarn.learn.rule import default_model_path

    started = time.perf_counter()
    out = campaign.parent / "test-untracked"
    sequences = scored(untracked_files(campaign, out), jobs, scheduler)
    model = read_model(default_model_path("none"))
    scores = untracked_scores(model, sequences)
    seconds = time.perf_counter() - started
    info, point = model.info, model.operating_point
    return [
        "## Without block identities",
        "",
        "The same held-out files with every block identity removed "
        '(`synth.untracked.without_identities`: `block_tracking = "none"`, each epoch\'s '
        "detected blocks dealt into slots in an order drawn afresh), kept in "
        "`build/campaigns/test-untracked`. Such a site's region is the blocks nearest the "
        "opening chosen again in every epoch, its hole measured by the longest H1 bar's "
        'death, its noise band estimated for that choice (docs/TOPOLOGY.md, "Untracked '
        'sites"); it has no movement key. Its learned model is one trained on untracked '
        "sites (`gprwarn/data/default_model_untracked.json`, `python "
        "scripts/build_default_model.py --untracked`: the training campaign with its "
        "identities removed, the same inputs and the same selection by folds of whole "
        f"sequences, gamma {info['gamma']:.3g}, sigma {info['sigma']:.3g}, error "
        f"{info['grouped_error']:.3f} on the folds; operating point allowing "
        f"{100 * point['false_alarm_target']:g} % alarms on the training campaign's stable "
        "epochs, the issue's 0 for quiet sites, where the tracked model allows 1 %). "
        "A displacement alarm needs every block matched from survey to survey: it cannot "
        "run on these files.",
        "",
        *untracked_text(tracked, scores, seconds),
        "",
        "Not blind to what was looked at. On the campaigns of the rigid simulator "
        "(before the twelfth session) this section was looked at several times: 91.1 % "
        "of the collapse-imminent epochs CRITICAL and 0 of 696 quiet epochs alarmed with "
        "the band dealt in slot order, 90.2 % with it in coordinate order (a correctness "
        "fix, `gprwarn.noise.estimate_untracked_band`), 87.0 % with a wider band for "
        "epochs that lost ring blocks (decided against on the training campaign, where it "
        "removed no false alarm and cost 1.2 points of detection in-sample), 85.4 % with "
        "a gate on the shrinking edge alone. The figures above are the first on the "
        "campaigns of the default (parallel-bond) simulator, with the untracked model "
        "retrained on its training campaign and nothing changed for them; on the rigid "
        "simulator's campaigns they moved by about a point and one quiet epoch with the "
        "band's random draws.",
    ]


def frame_error_table(ev: object, framed: object, framed_sequences: list) -> list[str]:
    """Quiet and collapsing sequences with frame errors, per method, beside the unshifted."""
    import numpy as np

    from gprwarn.learn import evaluate as lev

    d = ev.scores["displacement"].thresholds  # type: ignore[attr-defined]
    stats = [lev.displacement_statistic(q) for q in framed_sequences]
    raw = lev.displacement_levels(
        framed_sequences, stats, d["warning_sigmas"], d["critical_sigmas"]
    )
    index = {src: i for i, src in enumerate(ev.sequences)}  # type: ignore[attr-defined]
    findex = {Path(src).name: i for i, src in enumerate(framed.sequences)}  # type: ignore[attr-defined]
    rows = []
    shown = ("two_key", "movement", "rules", "model", "displacement (unregistered)")
    for method in shown:
        if method.startswith("displacement"):
            levels, base = raw, ev.levels["displacement"]  # type: ignore[attr-defined]
        else:
            levels, base = framed.levels[method], ev.levels[method]  # type: ignore[attr-defined]
        quiet_alarms, quiet_epochs = 0, 0
        for src in ev.quiet:  # type: ignore[attr-defined]
            lv = np.delete(levels[findex[Path(src).name]], 0)
            quiet_alarms += int((lv >= 1).sum())
            quiet_epochs += lv.size
        within = shifts = 0
        for src in ev.collapsing:  # type: ignore[attr-defined]
            ref = 0
            a = _first(levels[findex[Path(src).name]], 1, ref)
            b = _first(base[index[src]], 1, ref)
            shifts += 1
            within += a is not None and b is not None and abs(a - b) <= 1
        rows.append((method, f"{quiet_alarms} of {quiet_epochs}", f"{within} of {shifts}"))
    return [
        markdown_table(
            (
                "method",
                "quiet epochs alarmed, with frame errors",
                "collapsing sequences whose first alarm is within 1 epoch of the same "
                "sequence without frame errors",
            ),
            rows,
        )
    ]


def parameters_table(ev: object, sequences: list) -> str:
    """Campaign parameters and first-CRITICAL epochs of each collapsing sequence."""
    by_source = {s.source: s for s in sequences}
    names = ("peak_factor", "joint_spacing", "cover", "particle_radius", "noise", "missing")
    header = ("sequence", *names, "collapse", "model", "displacement")
    header += ("displacement_damaged", "h1_fixed")
    rows = []
    s = ev.scores  # type: ignore[attr-defined]
    for j, source in enumerate(ev.collapsing):  # type: ignore[attr-defined]
        attrs = by_source[source].attrs
        values = [_fmt(float(attrs.get(f"campaign_{n}", math.nan))) for n in names]
        c = ev.collapse_epochs[j]  # type: ignore[attr-defined]

        def first(method: str, c: int = c, j: int = j) -> str:
            lead = s[method].lead_critical[j]
            return "-" if lead is None else str(c - lead)

        methods = ("model", "displacement", "displacement_damaged", "h1_fixed")
        rows.append((Path(source).stem, *values, c, *(first(m) for m in methods)))
    return markdown_table(header, rows)


def quiet_table(ev: object, sequences: list) -> str:
    """Noise, missing blocks and alarmed epochs of each quiet sequence, per method."""
    from gprwarn.learn.evaluate import methods

    shown = methods(ev)  # type: ignore[arg-type]
    by_source = {s.source: s for s in sequences}
    rows = []
    index = {src: i for i, src in enumerate(ev.sequences)}  # type: ignore[attr-defined]
    for source in ev.quiet:  # type: ignore[attr-defined]
        seq = by_source[source]
        i = index[source]
        counts = []
        for m in shown:
            lv = ev.levels[m][i]  # type: ignore[attr-defined]
            counts.append(str(int((lv >= 1).sum())))
        rows.append(
            (
                Path(source).stem,
                _fmt(float(seq.attrs.get("campaign_noise", math.nan))),
                _fmt(float(seq.attrs.get("campaign_missing", math.nan))),
                seq.n_epochs - 1,
                *counts,
            )
        )
    return markdown_table(("sequence", "noise (m)", "missing", "epochs", *shown), rows)


def simulated(specs: list, directory: Path, jobs: int, scheduler: str | None) -> None:
    """Simulate what ``directory`` lacks of ``specs``, recording provenance if it simulated."""
    from synth.campaign import progress_line, run_campaign_or_exit

    todo = [s for s in specs if not (directory / f"{s.name}.nc").exists()]
    failed = run_campaign_or_exit(
        specs, directory, jobs=jobs, scheduler=scheduler, on_done=progress_line
    )
    if failed:
        sys.exit(f"campaign sequences failed: {failed}")
    if todo and not (directory / "provenance.json").exists():
        record_provenance(directory)


def scored(paths: list[str], jobs: int, scheduler: str | None) -> list:
    """The files as sites (``load_sequences``), on the cluster when given one; a cluster's
    trouble is one line and exit 1."""
    from gprwarn.exceptions import ClusterError
    from gprwarn.learn.dataset import load_sequences

    try:
        return load_sequences(paths, jobs=jobs, scheduler=scheduler)
    except ClusterError as exc:
        sys.exit(f"Error: {exc}")


def default_preset_section(
    directory: Path, model: object, coarse: object, jobs: int, scheduler: str | None
) -> list[str]:
    """The shipped warning on the same sites simulated at the study's resolution."""
    from gprwarn.learn import evaluate as ev
    from synth.campaign import PRESET_RANGES, RANGES, plan

    specs = plan(**DEFAULT_PRESET_CAMPAIGN)  # type: ignore[arg-type]
    simulated(specs, directory, jobs, scheduler)
    sequences = scored([str(directory / f"{s.name}.nc") for s in specs], jobs, scheduler)
    result = ev.evaluate_sequences(model, sequences)  # type: ignore[arg-type]
    two, coarse_two = result.scores["two_key"], coarse.scores["two_key"]  # type: ignore[attr-defined]
    earlier = two.mean_lead("critical") > coarse_two.mean_lead("critical")
    more_damaged = two.damaged_critical > coarse_two.damaged_critical
    fewer_imminent = two.imminent_critical < coarse_two.imminent_critical
    low, high, _ = PRESET_RANGES["default"]["particle_radius"]
    c_low, c_high, _ = RANGES["particle_radius"]
    k_low, k_high, _ = PRESET_RANGES["default"]["k0"]
    return [
        "## At the study's resolution: the same sites, default preset",
        "",
        f"`synth.campaign.plan(**{DEFAULT_PRESET_CAMPAIGN})`, kept in "
        f"`build/campaigns/{directory.name}` ({provenance(directory)}): "
        f"{len(result.sequences)} sequences, {len(result.collapsing)} of them collapsing, "
        f"{len(result.quiet)} quiet ({two.quiet_epochs} quiet epochs). Disks of "
        f"{low:g}-{high:g} m about the default preset's 0.625 m, where the held-out campaign's "
        f"are {c_low:g}-{c_high:g} m, and K0 drawn from {k_low:g}-{k_high:g} where the held-out "
        "campaign keeps 1.5; every other parameter of a blast sequence is the held-out "
        "campaign's sequence of the same name (same seed and index). The model and every "
        "threshold are the shipped ones, trained and set on the training campaign (disks "
        f"of {c_low:g}-{c_high:g} m, K0 1.5); "
        "the baselines' thresholds are set on these quiet sequences, as above. At this "
        "resolution a roof more often gives a block of a few decimetres a survey or more "
        "before it collapses, which coarser disks seldom do (docs/SIMULATOR.md, "
        '"Campaign sequences"; the crowns are in `truth_crown_displacement`). '
        "Against #14's targets:",
        "",
        *two_key_text(result, sequences),
        "",
        ev.summary_table(result),
        "",
        "Two keys, held-out campaign against these sequences: collapse-imminent epochs "
        f"CRITICAL {100 * coarse_two.imminent_critical:.1f} % against "
        f"{100 * two.imminent_critical:.1f} %, damaged epochs CRITICAL "
        f"{100 * coarse_two.damaged_critical:.1f} % against {100 * two.damaged_critical:.1f} %, "
        f"mean lead to the first CRITICAL {_fmt(coarse_two.mean_lead('critical'))} against "
        f"{_fmt(two.mean_lead('critical'))} epochs. Where roofs sag, red comes "
        f"{'earlier' if earlier else 'no earlier'}, and the shipped model, trained on disks "
        "of this size only in its finest bin and at K0 1.5 alone, escalates "
        f"{'more' if more_damaged else 'no more'} damaged rock and "
        f"gives CRITICAL to {'fewer' if fewer_imminent else 'no fewer'} imminent epochs. Only "
        f"{two.quiet_epochs} quiet epochs: one false alarm would be "
        f"{100 / max(two.quiet_epochs, 1):.2f} %.",
        "",
        "Lead times (epochs before collapse):",
        "",
        ev.lead_table(result),
    ]


def provenance(directory: Path) -> str:
    """What simulated a campaign directory, from its ``provenance.json``, or "unknown"."""
    import json

    path = directory / "provenance.json"
    if not path.is_file():
        return "unknown (no provenance.json: simulated before provenance was recorded)"
    data = json.loads(path.read_text())
    commit = data.get("simulator_commit", "?")
    state = "" if not data.get("simulator_dirty") else ", with uncommitted changes to synth/"
    where = data.get("simulator_path", "?")
    return (
        f"`synth` at commit {commit[:12]}{state}, imported from `{where}` "
        f"(recorded {data.get('simulated', '?')})"
    )


def record_provenance(directory: Path) -> None:
    """Write ``provenance.json``: the commit of the ``synth`` that is simulating the campaign."""
    import datetime
    import json
    import subprocess

    import synth

    where = Path(synth.__file__).resolve().parent

    def git(*args: str) -> str:
        out = subprocess.run(["git", "-C", str(where), *args], capture_output=True, text=True)
        return out.stdout.strip()

    data = {
        "simulator_commit": git("rev-parse", "HEAD"),
        "simulator_dirty": bool(git("status", "--porcelain", "--", ".")),
        "simulator_path": str(where),
        "simulated": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
    }
    (directory / "provenance.json").write_text(json.dumps(data, indent=1))


def quiet_cause_table(ev: object, sequences: list) -> str:
    """Quiet epochs and the ungated and gated model's alarms, by blocks missing in the epoch."""
    index = {src: i for i, src in enumerate(ev.sequences)}  # type: ignore[attr-defined]
    by_source = {s.source: s for s in sequences}
    bins = ((0, 0, "0"), (1, 1, "1"), (2, 2, "2"), (3, 3, "3"), (4, 10**9, "4 or more"))
    from gprwarn.learn.inputs import gate_open

    counts = {label: [0, 0, 0, 0, 0] for *_, label in bins}  # epochs, ungated, gated, count, gate
    for source in ev.quiet:  # type: ignore[attr-defined]
        seq = by_source[source]
        i = index[source]
        ungated = ev.levels.get("model_ungated", ev.levels["model"])[i]  # type: ignore[attr-defined]
        gated = ev.levels["model"][i]  # type: ignore[attr-defined]
        for k, obs in enumerate(seq.observations):
            if k == seq.reference_index:
                continue
            label = next(lb for lo, hi, lb in bins if lo <= obs.n_missing <= hi)
            c = counts[label]
            c[0] += 1
            c[1] += int(ungated[k] >= 1)
            c[2] += int(gated[k] >= 1)
            moved = abs(float(obs.features.get("h1_count", math.nan)) - seq.reference.h1_count)
            c[3] += int(moved >= 2)
            c[4] += int(gate_open(seq.reference, obs))
    header = (
        "region blocks missing in the epoch",
        "quiet epochs",
        "H1 count 2+ bars off the reference",
        "ungated model alarms",
        "longest H1 bar outside its band (gate open)",
        "gated model alarms",
    )
    rows = []
    for *_, label in bins:
        n, u, g, moved, opened = counts[label]
        rows.append((label, n, moved, u, opened, g))
    return markdown_table(header, rows)


#: Inputs that are levels of the epoch's own barcode rather than changes against the reference.
LEVEL_INPUTS = ("h1_sum_ratio", "h1_count_ratio", "h0_mean_ratio")


def quiet_cause_text(
    ev: object, sequences: list, training: list | None, model: object
) -> list[str]:
    """Where the ungated classifier's quiet alarms fall, in sentences from the numbers.

    ``training`` are the model's training sequences (None when its campaign is
    not at hand): their quiet epochs give the range an input has on quiet rock.
    """
    import numpy as np

    from gprwarn.learn.inputs import INPUT_NAMES

    if "model_ungated" not in ev.levels:  # type: ignore[attr-defined]
        return ["The model has no gate; every epoch is the classifier's to decide."]
    index = {src: i for i, src in enumerate(ev.sequences)}  # type: ignore[attr-defined]
    by_source = {s.source: s for s in sequences}
    per_site, rows = [], []
    for source in ev.quiet:  # type: ignore[attr-defined]
        seq = by_source[source]
        lv = ev.levels["model_ungated"][index[source]]  # type: ignore[attr-defined]
        per_site.append((int((lv >= 1).sum()), Path(source).stem, len(lv) - 1))
        X = seq.inputs()
        for k, obs in enumerate(seq.observations):
            if k != seq.reference_index:
                moved = abs(float(obs.features["h1_count"]) - seq.reference.h1_count) >= 2
                rows.append((bool(lv[k] >= 1), moved, X[k]))
    per_site.sort(reverse=True)
    total = sum(n for n, *_ in per_site)
    alarmed = sum(n > 0 for n, *_ in per_site)
    top = per_site[:3]
    top_text = ", ".join(f"{name} {n} of {epochs}" for n, name, epochs in top if n)
    hit = np.array([a for a, _, _ in rows])
    moved = np.array([m for _, m, _ in rows])

    def share(mask: np.ndarray, where: np.ndarray) -> str:
        return f"{100 * mask[where].mean():.0f} %" if where.any() else "-"

    out = [
        f"Without its gate the classifier alarms on {total} quiet epochs, on {alarmed} of "
        f"the {len(per_site)} quiet sites; the three worst hold "
        f"{sum(n for n, *_ in top)} of them ({top_text}). What those epochs have in common:",
        "",
    ]
    if training:
        quiet_x = np.concatenate(
            [t.inputs()[1:] for t in training if t.attrs.get("campaign_quiet")]
        )
        lo, hi = np.percentile(quiet_x, 1, axis=0), np.percentile(quiet_x, 99, axis=0)
        cols = [INPUT_NAMES.index(n) for n in LEVEL_INPUTS]
        X = np.stack([x for _, _, x in rows])
        outside = ((X[:, cols] < lo[cols]) | (X[:, cols] > hi[cols])).any(axis=1)
        neither = hit & ~outside & ~moved
        out += [
            "- *Site-level inputs.* Three inputs are levels of the epoch's own barcode, "
            f"not changes against the reference ({', '.join(f'`{n}`' for n in LEVEL_INPUTS)}"
            "). A held-out site whose rock (parameter bins training never saw) gives "
            "another H1 structure can sit where training had damaged epochs. Of the "
            f"alarmed quiet epochs {share(outside, hit)} have one of them outside the "
            "central 98 % of the training campaign's quiet epochs, against "
            f"{share(outside, ~hit)} of the quiet epochs not alarmed.",
        ]
    else:
        neither = hit & ~moved
    out += [
        "- *Undetected blocks.* The longest H1 bar is compared with the reference on the "
        "same blocks, so its drop stays inside the noise band; the number of H1 bars is "
        "not: missing blocks of a 42-block region take bars away, where the band's count "
        "spread (position noise alone) is under one bar. Of the alarmed quiet epochs "
        f"{share(moved, hit)} have an H1 count 2 or more bars off the reference, against "
        f"{share(moved, ~hit)} of those not alarmed (the table below, by blocks missing).",
        f"- The remaining {int(neither.sum())} alarmed epochs have neither: there the "
        "classifier's boundary between stable and damaged runs through quiet rock.",
        "",
        f"Training on more quiet sites ({model.info.get('campaign', {}).get('sequences', '?')}"  # type: ignore[attr-defined]
        " training sequences, a "
        f"{model.info.get('campaign', {}).get('quiet_fraction', '?')} share of them quiet, "  # type: ignore[attr-defined]
        "against 8 quiet of 32 before) did not remove them. The gate removes them by "
        "construction: the model may speak only where the hole itself has left its noise "
        "band (the table's last columns: how often that happened on these quiet sites, "
        "and what the gated model then said).",
    ]
    return out


def parameter_gain_table(ev: object, sequences: list) -> str:
    """Lead of the model's first CRITICAL over the displacement alarms', by parameter half."""
    by_source = {s.source: s for s in sequences}
    s = ev.scores  # type: ignore[attr-defined]
    names = ("peak_factor", "joint_spacing", "cover", "particle_radius", "noise", "missing")
    header = (
        "parameter",
        "half (sequences)",
        "model lead",
        "displacement lead",
        "gain",
        "displacement_damaged lead",
        "gain",
        "model earlier / same / later than displacement",
    )
    rows = []
    collapsing = list(ev.collapsing)  # type: ignore[attr-defined]

    def mean(xs: list[int | None]) -> float:
        known = [x for x in xs if x is not None]
        return sum(known) / len(known) if known else math.nan

    for name in names:
        values = [
            float(by_source[src].attrs.get(f"campaign_{name}", math.nan)) for src in collapsing
        ]
        cut = sorted(values)[len(values) // 2] if values else math.nan
        for label, pick in (("low", lambda v, c=cut: v < c), ("high", lambda v, c=cut: v >= c)):
            idx = [j for j, v in enumerate(values) if pick(v)]
            if not idx:
                continue
            lm = [s["model"].lead_critical[j] for j in idx]
            ld = [s["displacement"].lead_critical[j] for j in idx]
            ldd = [s["displacement_damaged"].lead_critical[j] for j in idx]
            earlier = sum(
                a is not None and (b is None or a > b) for a, b in zip(lm, ld, strict=True)
            )
            later = sum(
                b is not None and (a is None or a < b) for a, b in zip(lm, ld, strict=True)
            )
            rows.append(
                (
                    name,
                    f"{label} ({'<' if label == 'low' else '>='} {_fmt(cut)}; {len(idx)})",
                    _fmt(mean(lm)),
                    _fmt(mean(ld)),
                    _fmt(mean(lm) - mean(ld)),
                    _fmt(mean(ldd)),
                    _fmt(mean(lm) - mean(ldd)),
                    f"{earlier} / {len(idx) - earlier - later} / {later}",
                )
            )
    return markdown_table(header, rows)


def standing_table(ev: object) -> str:
    """Blast sequences that never collapse: epochs at CRITICAL and WARNING per method."""
    from gprwarn.learn.evaluate import methods

    index = {src: i for i, src in enumerate(ev.sequences)}  # type: ignore[attr-defined]
    shown = methods(ev)  # type: ignore[arg-type]
    rows = []
    for src in ev.sequences:  # type: ignore[attr-defined]
        i = index[src]
        if src in ev.collapsing or src in ev.quiet:  # type: ignore[attr-defined]
            continue
        cells = []
        for m in shown:
            lv = ev.levels[m][i]  # type: ignore[attr-defined]
            cells.append(f"{int((lv == 2).sum())} / {int((lv == 1).sum())}")
        n = len(ev.levels["model"][i]) - 1  # type: ignore[attr-defined]
        rows.append((Path(src).stem, n, *cells))
    return markdown_table(
        ("sequence", "epochs", *(f"{m} CRITICAL / WARNING" for m in shown)), rows
    )


def main() -> None:
    from gprwarn.learn import evaluate as ev
    from gprwarn.learn import labels
    from gprwarn.learn.model import load_learned_model
    from gprwarn.learn.rule import default_model_path
    from synth.campaign import RANGES, plan

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--campaign", type=Path, default=ROOT / "build" / "campaigns" / "test")
    parser.add_argument("--model", type=Path, default=default_model_path())
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="simulate and score the campaigns on dask.distributed: a scheduler's address "
        "(tcp://host:8786) or 'local' (docs/CLUSTER.md)",
    )
    parser.add_argument("--docs", type=Path, default=ROOT / "docs")
    parser.add_argument(
        "--candidate",
        type=Path,
        default=ROOT / "build" / "models" / "inputs_v2.json",
        help="another model scored beside the shipped one when the file exists (built by "
        "scripts/build_default_model.py --input-version 2 --out build/models/inputs_v2.json)",
    )
    parser.add_argument(
        "--train-campaign",
        type=Path,
        default=ROOT / "build" / "campaigns" / "train",
        help="the default model's training campaign (diagnosis, the forecast method's choice)",
    )
    args = parser.parse_args()

    specs = plan(**CAMPAIGN)
    cluster = (args.jobs, args.scheduler)
    simulated(specs, args.campaign, *cluster)
    start = time.perf_counter()
    sequences = scored([str(args.campaign / f"{s.name}.nc") for s in specs], *cluster)
    model = load_learned_model(args.model)
    candidate = load_learned_model(args.candidate) if args.candidate.is_file() else None
    result = ev.evaluate_sequences(
        model, sequences, candidates={CANDIDATE: candidate} if candidate else None
    )
    seconds = time.perf_counter() - start
    training = None
    train_dir = args.train_campaign
    if (train_dir / "campaign.json").is_file():  # the default model's campaign, for the diagnosis
        training = scored([str(train_dir)], *cluster)
    plot = args.docs / "evaluation_lead_time.png"
    ev.plot_lead_times(result, str(plot))
    specificity = args.docs / "evaluation_lead_specificity.png"
    ev.plot_lead_specificity(result, str(specificity))
    framed_sequences = scored(
        frame_error_files(args.campaign, args.campaign.parent / "test-frame"), *cluster
    )
    framed = ev.evaluate_sequences(model, framed_sequences)
    forecasts = ev.forecast_scores(
        model, sequences, result.levels["two_key"], steps=FORECAST_STEPS
    )
    train_forecasts = None
    if training is not None:
        trained = ev.evaluate_sequences(model, training)
        train_forecasts = ev.forecast_scores(
            model, training, trained.levels["two_key"], steps=FORECAST_STEPS
        )

    info = model.info
    point = model.operating_point
    shown = args.model.relative_to(ROOT) if args.model.is_relative_to(ROOT) else args.model
    m = result.scores["model"]
    out = [
        "# Evaluation of the learned warning",
        "",
        "Regenerate with `python scripts/evaluate.py --jobs 2` (the held-out campaign is "
        "simulated once and kept in `build/campaigns/test`; this page and "
        "`evaluation_lead_time.png` are written from it in one run). The same tables for "
        "any labelled files: `gprwarn evaluate DIR... [--model M]`.",
        "",
        f"> **Provenance.** Held-out campaign: {provenance(args.campaign)}. Training campaign "
        f"of the model (`build/campaigns/train`, `scripts/build_default_model.py`): "
        f"{provenance(train_dir)}. (A worktree of a commit, `git worktree add`, keeps a "
        "campaign's simulator fixed while `synth/` changes in the main checkout: "
        "`PYTHONPATH` naming a directory whose `synth` is the worktree's.)",
        "",
        "## What was evaluated",
        "",
        f"- Model: `{shown}`"
        f", trained by `scripts/build_default_model.py` on {info.get('sequences')} sequences "
        f"({info.get('epochs')} epochs: {info.get('epochs_per_state')}), LS-SVM "
        f"gamma {_fmt(info.get('gamma'))}, sigma {_fmt(info.get('sigma'))}, "
        f"{_selection(info)}",
        f"- Gate: `{model.gate}`: the model raises no level on an epoch whose longest H1 bar "
        "is inside its noise band (both edges, at the epoch's uncertainty: the band of "
        "`gprwarn.core`, 4 standard deviations by default), nor where there is no band "
        "(no position uncertainty; every campaign file has one); "
        "`gprwarn.learn.inputs.gate_open`. Operating point, set on the training campaign "
        f"only (out-of-site decisions of its {point.get('stable_epochs', '?')} stable epochs, "
        f"through the gate, {100 * point.get('false_alarm_target', math.nan):g} % false "
        "alarms allowed, never below the argmax classifier's 0, except that the critical "
        "threshold goes as far below 0 as it takes to give CRITICAL to "
        f"{100 * point.get('detection_target', 0.0):g} % of the training epochs labelled "
        "collapse imminent, within the false-alarm allowance): warning score > "
        f"{_fmt(point.get('warning'))}, critical score > {_fmt(point.get('critical'))}. "
        "Nothing on this page was fitted or tuned on the held-out campaign, except the "
        "baselines' thresholds (matched to the model's false-alarm rates, as the issue "
        "asks).",
        f"- Held-out campaign: `synth.campaign.plan(**{CAMPAIGN})`: "
        f"{len(result.sequences)} sequences, {len(result.collapsing)} of them collapsing, "
        f"{len(result.quiet)} quiet ({m.quiet_epochs} quiet epochs after their reference). "
        "Quiet sites cost seconds to simulate, so there are enough of them that one false "
        f"alarm is {100 / max(m.quiet_epochs, 1):.2f} % and the 1 % target allows "
        f"{math.floor(0.01 * m.quiet_epochs)}: with the previous 116 quiet epochs one alarm "
        "was already 0.9 %. Seed and parameter values not used in training: every "
        "parameter is drawn from the odd bins of its range (training used the even ones):",
        "",
        markdown_table(
            ("parameter", "range", "bins"),
            [
                (name, f"{low:g} - {high:g}{' (log)' if log else ''}", "6, odd")
                for name, (low, high, log) in RANGES.items()
            ],
        ),
    ]
    out += [
        "",
        "- Damage states (`gprwarn/learn/labels.py`): collapse when the crown has moved "
        f"{100 * labels.COLLAPSE_CROWN:g} % of the opening height since the reference; "
        "collapse imminent when collapsed or the crown moved "
        f"{100 * labels.IMMINENT_GROWTH:g} % of the height in one epoch; damaged from "
        f"{100 * labels.DAMAGE_CROWN:g} % of the height or {100 * labels.DAMAGE_BROKEN:g} % "
        "more broken bonds. Lead time = collapse epoch minus first alarm epoch.",
        "- Baselines: `displacement` is the largest region-block displacement since the "
        "reference over the epoch's position uncertainty, its WARNING and CRITICAL "
        "thresholds set on these quiet sequences to the model's false-alarm rates "
        f"({_fmt(result.scores['displacement'].thresholds.get('warning_sigmas'))} and "
        f"{_fmt(result.scores['displacement'].thresholds.get('critical_sigmas'))} sigma); "
        "`displacement_damaged` is the same statistic with its CRITICAL threshold "
        "set to the model's rate of CRITICAL on damaged epochs ("
        f"{_fmt(result.scores['displacement_damaged'].thresholds.get('critical_sigmas'))} "
        "sigma): as reluctant as the model to escalate blasted rock that is not collapsing; "
        "`h1_fixed` is the study's fixed criterion (CRITICAL once the longest H1 bar is "
        "0.6 % below the reference); `rules` is the monitoring core's noise-band rules on "
        "the barcode; `rules_and_model` the topology key (rules and model, what was shipped "
        "before the movement channel); `movement` the movement key alone (WARNING only); "
        "`two_key` both keys, as shipped; "
        "`model_ungated` is the model without its gate (a diagnostic, see below).",
        f"- Evaluation time (ingest of the campaign and scoring): {seconds:.0f} s.",
        "",
        "## Two keys: amber from movement, red from the topology",
        "",
        "The level `gprwarn ingest` stores (`two_key`): WARNING when either channel "
        "leaves its noise band, the movement key (`movement`: each epoch registered on the "
        "reference's far-field blocks, then the ring's pooled convergence over its noise "
        "against 4, and the largest block displacement over its noise against what noise "
        "alone exceeds once in 15,000 epochs; thresholds from the noise model, not fitted), "
        "or the topology key (`rules_and_model`); CRITICAL only from the topology key. "
        "Its first alarm against the displacement alarm, whose thresholds are set on these "
        "very quiet sequences (the issue's comparison at the same false-alarm rate):",
        "",
        *two_key_text(result, sequences),
        "",
        "![lead against specificity](evaluation_lead_specificity.png)",
        "",
        "Each method's mean lead to the first CRITICAL against its share of damaged "
        "epochs escalated to CRITICAL: up and to the left is better on both.",
        "",
        "### With survey-frame errors",
        "",
        "The same held-out files with an independent rigid error on every epoch "
        "(`synth.frame`: shifts up to 0.5 m, rotations up to 0.5 degrees about the "
        "opening), kept in `build/campaigns/test-frame`. The displacement alarm keeps the "
        "thresholds it had without the errors and is not registered; the topology needs "
        "no registration (a barcode does not change under rigid motion).",
        "",
        *frame_error_table(result, framed, framed_sequences),
        "",
        *untracked_section(args.campaign, result, *cluster),
        "",
        "## Against the targets",
        "",
        *verdict(result),
        "",
        *candidate_text(result, model, candidate, args.candidate),
        "## Forecasts of red: how many more surveys until CRITICAL",
        "",
        *forecast_text(forecasts, train_forecasts),
        "",
        "## Every method",
        "",
        ev.summary_table(result),
        "",
        "Lead times in epochs before the collapse epoch; (missed) counts collapsing "
        "sequences where the method never alarmed.",
        "",
        "![lead time per method](evaluation_lead_time.png)",
        "",
        *default_preset_section(
            args.campaign.parent / "test-default", model, result, args.jobs, args.scheduler
        ),
        "",
        "## Why the model alarmed on quiet epochs, and the gate",
        "",
        *quiet_cause_text(result, sequences, training, model),
        "",
        quiet_cause_table(result, sequences),
        "",
        "## Where the model helps, and where it does not",
        "",
        "Lead of the first CRITICAL, by half of each campaign parameter's range over the "
        "collapsing sequences (gain = model minus the displacement alarm, epochs):",
        "",
        parameter_gain_table(result, sequences),
        "",
        "Blast sequences that never collapse: epochs at CRITICAL / WARNING per method "
        "(after the reference):",
        "",
        standing_table(result),
        "",
        "## Confusion tables (true state against level, per epoch)",
        "",
    ]
    for name in ev.methods(result):
        out += [f"### {name}", "", ev.confusion_table(result.scores[name]), ""]
    out += [
        "## Quiet sequences: alarmed epochs per method",
        "",
        "Noise only, but a share of the blocks goes undetected in each epoch "
        "(`missing`, drawn afresh every epoch): the region's barcode is computed "
        "without them.",
        "",
        quiet_table(result, sequences),
        "",
        "## Collapsing sequences: parameters and first CRITICAL epoch",
        "",
        parameters_table(result, sequences),
        "",
        "## Lead time per sequence (first alarm / first CRITICAL)",
        "",
        ev.lead_table(result),
        "",
    ]
    (args.docs / "EVALUATION.md").write_text("\n".join(out))
    print("\n".join(verdict(result)))
    print(f"wrote {args.docs / 'EVALUATION.md'} and {plot}")


if __name__ == "__main__":
    main()
