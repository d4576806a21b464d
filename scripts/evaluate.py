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
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: The held-out campaign: its own seed, the test bins of every range, longer quiet sites.
CAMPAIGN = {
    "sequences": 16,
    "seed": 7331,
    "blasts": 10,
    "quiet_fraction": 0.25,
    "quiet_epochs": 30,
    "split": "test",
}

#: The issue's targets.
TARGET_DETECTION = 0.95
TARGET_FALSE_ALARM = 0.01
TARGET_LEAD_GAIN = 1.0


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
    lines.append(
        f"- Quiet epochs with a model alarm: {100 * fa:.2f} % of {m.quiet_epochs} "
        f"(target <= {100 * TARGET_FALSE_ALARM:.0f} %): "
        f"**{'met' if fa <= TARGET_FALSE_ALARM else 'not met'}**."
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


def parameters_table(ev: object, sequences: list) -> str:
    """Campaign parameters and first-CRITICAL epochs of each collapsing sequence."""
    by_source = {s.source: s for s in sequences}
    names = ("peak_factor", "joint_spacing", "cover", "particle_radius", "noise", "missing")
    head = "| sequence | " + " | ".join(names) + " | collapse | model | displacement | "
    head += "displacement_damaged | h1_fixed |"
    rows = [head, "|---" * (len(names) + 6) + "|"]
    s = ev.scores  # type: ignore[attr-defined]
    for j, source in enumerate(ev.collapsing):  # type: ignore[attr-defined]
        attrs = by_source[source].attrs
        values = " | ".join(_fmt(float(attrs.get(f"campaign_{n}", math.nan))) for n in names)
        c = ev.collapse_epochs[j]  # type: ignore[attr-defined]

        def first(method: str, c: int = c, j: int = j) -> str:
            lead = s[method].lead_critical[j]
            return "-" if lead is None else str(c - lead)

        rows.append(
            f"| {Path(source).stem} | {values} | {c} | {first('model')} | "
            f"{first('displacement')} | {first('displacement_damaged')} | {first('h1_fixed')} |"
        )
    return "\n".join(rows)


def quiet_table(ev: object, sequences: list) -> str:
    """Noise, missing blocks and alarmed epochs of each quiet sequence, per method."""
    from gprwarn.learn.evaluate import METHODS

    by_source = {s.source: s for s in sequences}
    rows = [
        "| sequence | noise (m) | missing | epochs | " + " | ".join(METHODS) + " |",
        "|---" * (4 + len(METHODS)) + "|",
    ]
    index = {src: i for i, src in enumerate(ev.sequences)}  # type: ignore[attr-defined]
    for source in ev.quiet:  # type: ignore[attr-defined]
        seq = by_source[source]
        i = index[source]
        counts = []
        for m in METHODS:
            lv = ev.levels[m][i]  # type: ignore[attr-defined]
            counts.append(str(int((lv >= 1).sum())))
        rows.append(
            f"| {Path(source).stem} | {_fmt(float(seq.attrs.get('campaign_noise', math.nan)))} | "
            f"{_fmt(float(seq.attrs.get('campaign_missing', math.nan)))} | "
            f"{seq.n_epochs - 1} | " + " | ".join(counts) + " |"
        )
    return "\n".join(rows)


def main() -> None:
    from gprwarn.learn import evaluate as ev
    from gprwarn.learn import labels
    from gprwarn.learn.inputs import load_sequences
    from gprwarn.learn.model import load_learned_model
    from gprwarn.learn.rule import default_model_path
    from synth.campaign import RANGES, plan, progress_line, run_campaign

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--campaign", type=Path, default=ROOT / "build" / "campaigns" / "test")
    parser.add_argument("--model", type=Path, default=default_model_path())
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--docs", type=Path, default=ROOT / "docs")
    args = parser.parse_args()

    specs = plan(**CAMPAIGN)
    failed = run_campaign(specs, args.campaign, jobs=args.jobs, on_done=progress_line)
    if failed:
        sys.exit(f"campaign sequences failed: {failed}")
    start = time.perf_counter()
    sequences = load_sequences(
        [str(args.campaign / f"{s.name}.nc") for s in specs], jobs=args.jobs
    )
    model = load_learned_model(args.model)
    result = ev.evaluate_sequences(model, sequences)
    seconds = time.perf_counter() - start
    plot = args.docs / "evaluation_lead_time.png"
    ev.plot_lead_times(result, str(plot))

    info = model.info
    shown = args.model.relative_to(ROOT) if args.model.is_relative_to(ROOT) else args.model
    out = [
        "# Evaluation of the learned warning",
        "",
        "Regenerate with `python scripts/evaluate.py --jobs 2` (the held-out campaign is "
        "simulated once and kept in `build/campaigns/test`; this page and "
        "`evaluation_lead_time.png` are written from it in one run). The same tables for "
        "any labelled files: `gprwarn evaluate DIR... [--model M]`.",
        "",
        "## What was evaluated",
        "",
        f"- Model: `{shown}`"
        f", trained by `scripts/build_default_model.py` on {info.get('sequences')} sequences "
        f"({info.get('epochs')} epochs: {info.get('epochs_per_state')}), LS-SVM "
        f"gamma {_fmt(info.get('gamma'))}, sigma {_fmt(info.get('sigma'))}, leave-one-out "
        f"error {_fmt(info.get('loo_error'))}.",
        f"- Held-out campaign: `synth.campaign.plan(**{CAMPAIGN})`: "
        f"{len(result.sequences)} sequences, {len(result.collapsing)} of them collapsing, "
        f"{len(result.quiet)} quiet. Seed and parameter values not used in training: every "
        "parameter is drawn from the odd bins of its range (training used the even ones):",
        "",
        "| parameter | range | bins |",
        "|---|---|---|",
    ]
    for name, (low, high, log) in RANGES.items():
        out.append(f"| {name} | {low:g} - {high:g}{' (log)' if log else ''} | 6, odd |")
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
        "0.6 % below the reference); `rules` is the monitoring core's noise-band rules.",
        f"- Evaluation time (ingest of the campaign and scoring): {seconds:.0f} s.",
        "",
        "## Against the targets",
        "",
        *verdict(result),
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
        "## Confusion tables (true state against level, per epoch)",
        "",
    ]
    for name in ev.METHODS:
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
