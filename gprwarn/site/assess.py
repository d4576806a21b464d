"""Assessing a site: the rules it is evaluated by and the levels of its stored epochs.

The core rules (:func:`gprwarn.core.build_rules`) and, for a site whose
settings name one, its learned model (:mod:`gprwarn.learn.rule`): this is the
layer that puts the two together, so the core never imports a model.
"""

from __future__ import annotations

from gprwarn.core import (
    Level,
    Reference,
    Rule,
    WarningSettings,
    build_rules,
    evaluate,
    hold,
    lookback,
    observe,
)
from gprwarn.store import Assessment, SiteRecord, Store


def site_rules(settings: WarningSettings) -> list[Rule]:
    """Every rule a site with these settings is evaluated by: the core's, then its model's.

    The learned model is imported only for a site that names one
    (``settings.extra["model"]``), which keeps model-free ingests light. A
    model that cannot be loaded raises
    :class:`~gprwarn.exceptions.LearnedModelError`: a site told to use a
    model must not silently run without it.
    """
    rules = build_rules(settings)
    if settings.extra.get("model") is not None:
        from gprwarn.learn.rule import learned_rule_factory

        learned = learned_rule_factory(settings)
        if learned is not None:
            rules.append(learned)
    return rules


def reevaluate(store: Store, site: SiteRecord, since_ns: int | None = None) -> int:
    """Re-evaluate the warnings of a site's epochs at or after ``since_ns``, in time order.

    Reads only the stored features (no file, no barcode). Returns how many
    epochs were evaluated. Must run inside a transaction.
    """
    settings = WarningSettings.from_dict(site.settings)
    rules = site_rules(settings)
    reference = Reference.from_dict(site.reference)
    # At least one epoch back: a level may be held over from the previous epoch.
    back = max(lookback(rules), 1)
    summaries = store.summaries(site.site_id, since_ns=since_ns, lookback=back)
    history = [observe(s) for s in summaries]
    assessments = []
    previous: Level | None = None
    for index, summary in enumerate(summaries):
        if since_ns is not None and summary.time_ns < since_ns:
            previous = Level(summary.level)
            continue
        verdict = hold(evaluate(rules, reference, history, index), previous)
        findings = [f.to_dict() for f in verdict.findings]
        assessments.append(Assessment(summary.time_ns, int(verdict.level), findings))
        previous = verdict.level
    store.set_assessments(site.site_id, assessments)
    return len(assessments)
