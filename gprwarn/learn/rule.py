"""The learned model as a warning rule of the monitoring core.

A site's epochs are classified into damage states by the model at its
operating point (thresholds on two decision scores, set on the training
campaign for at most 1 % false alarms on its stable epochs); the state
becomes a level: ``damaged`` -> WARNING, ``collapse imminent`` -> CRITICAL,
``stable`` -> nothing to say. Findings carry the model's name as their rule
(``"model"`` for the shipped default), so the level shown says the model
raised it, and the predicted state in their reason.

The gate: a model trained by this gprwarn says nothing on an epoch whose
longest H1 bar is inside its noise band, or that has no band (no position
uncertainty) at all (:func:`gprwarn.learn.inputs.gate_open`).
It can therefore never raise a quiet site whose hole stays within what
measurement noise gives, and where the hole has left the band it decides
between WARNING and CRITICAL (and may leave the epoch to the core rules).

Wiring: the site pipeline (:func:`gprwarn.site.assess.site_rules`) adds
this rule to the core's for a site whose ``WarningSettings.extra["model"]``
names a model file, or ``"default"`` for the shipped one. ``gprwarn ingest``
stores ``"default"`` for a new site unless told ``--model none`` or
``--model FILE``: the shipped model is on by default (docs/EVALUATION.md gives
its held-out figures). ``WarningSettings()`` in the Python API has no model:
the core rules alone.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gprwarn.core import Finding, Level, Observation, Reference, Rule
from gprwarn.exceptions import LearnedModelError
from gprwarn.learn.inputs import epoch_inputs, gate_open
from gprwarn.learn.predict import State, read_model

#: State value -> level it raises (None: the rule has nothing to say).
STATE_LEVELS: dict[int, Level | None] = {
    State.STABLE: None,
    State.DAMAGED: Level.WARNING,
    State.COLLAPSE_IMMINENT: Level.CRITICAL,
}

#: ``WarningSettings.extra["model"]`` values that turn the learned rule off.
OFF = ("none", "off", "")
#: ``WarningSettings.extra["model"]`` value naming the shipped model.
DEFAULT = "default"
#: The stored setting of a site without block identities founded with :data:`DEFAULT`:
#: the shipped model trained on such sites.
DEFAULT_UNTRACKED = "default-untracked"


def default_model_path(block_tracking: str = "tracked") -> Path:
    """The model shipped with gprwarn for sites of this ``block_tracking``.

    ``gprwarn/data/default_model.json`` for tracked sites,
    ``gprwarn/data/default_model_untracked.json`` for sites without block
    identities (``"none"``), trained on the same campaign with its identities
    removed (docs/EVALUATION.md, "Without block identities").
    """
    name = "default_model.json" if block_tracking == "tracked" else "default_model_untracked.json"
    return Path(__file__).resolve().parent.parent / "data" / name


@dataclass(frozen=True, eq=False)
class LearnedRule(Rule):
    """Raises the level of the damage state a learned model predicts for an epoch.

    Parameters
    ----------
    model
        A :class:`~gprwarn.learn.model.LearnedModel`.
    source
        Where the model was loaded from (shown in findings).
    """

    model: Any
    source: str = ""

    @property
    def name(self) -> str:
        return str(self.model.name)

    @property
    def lookback(self) -> int:
        return int(self.model.trend_epochs)

    @property
    def channel(self) -> str:
        """ "topology", or "topology+movement" for a model whose inputs include the movement."""
        return "topology" if int(self.model.input_version) < 2 else "topology+movement"

    def evaluate(
        self, reference: Reference, history: Sequence[Observation], index: int
    ) -> Finding | None:
        x = epoch_inputs(reference, history, index, int(self.model.input_version))
        if not all(math.isfinite(v) for v in x):
            return None  # no barcode to read: the coverage rule speaks for such epochs
        if getattr(self.model, "gate", "none") != "none" and not gate_open(
            reference, history[index]
        ):
            return (
                None  # the hole is inside its noise band: nothing moved that noise cannot explain
            )
        states, warn, crit = self.model.assess(x)
        state = int(states[0])
        level = STATE_LEVELS.get(state)
        if level is None:
            return None
        key = "critical" if state == 2 else "warning"
        score = float(crit[0] if state == 2 else warn[0])
        threshold = float(self.model.operating_point[key])
        return Finding(
            self.name,
            level,
            f"learned model predicts '{State(state).label}' "
            f"({key} score {score:.2f} > {threshold:.2f}"
            f"{', ' + self.source if self.source else ''})",
            score,
            threshold,
        )


_CACHE: dict[tuple[str, int, int], Any] = {}


def load_rule(path: str | os.PathLike[str]) -> LearnedRule:
    """A rule for the model file at ``path`` (loaded once per file version per process)."""
    p = Path(path)
    try:
        stat = p.stat()
    except OSError as exc:
        raise LearnedModelError(str(p), "(file)", f"cannot be read: {exc.strerror}") from None
    key = (str(p.resolve()), stat.st_mtime_ns, stat.st_size)
    if key not in _CACHE:
        _CACHE.clear()  # one model per process in practice; never grow without bound
        _CACHE[key] = read_model(p)
    return LearnedRule(_CACHE[key], source=p.name)


def rule_for(chosen: object) -> LearnedRule | None:
    """The learned rule a model setting names: a model file's path, ``"default"`` for the
    shipped model, or None (or ``"none"``) for no learned rule.

    A model that cannot be loaded raises :class:`LearnedModelError` (naming the
    file, the field and the rule): a site told to use a model must not silently
    run without it.
    """
    if chosen is None or str(chosen).strip().lower() in OFF:
        return None
    if str(chosen).strip().lower() == DEFAULT:
        return load_rule(default_model_path())
    if str(chosen).strip().lower() == DEFAULT_UNTRACKED:
        return load_rule(default_model_path("none"))
    return load_rule(str(chosen))


def model_for(chosen: object, block_tracking: str) -> object:
    """The model setting a new site of this ``block_tracking`` stores for ``chosen``.

    A model learns the inputs of one kind of site: a tracked region's hole is
    its longest H1 bar's length on fixed blocks, an untracked one's the bar's
    death on blocks chosen in every epoch (docs/TOPOLOGY.md). So
    :data:`DEFAULT` becomes the shipped model of the site's kind, a model file
    is kept where it was trained on the site's kind, and a model of the other
    kind gives ``"none"``: the rules alone, as the stored setting then says.
    None (no model asked) stays None.

    Raises
    ------
    LearnedModelError
        When the model cannot be loaded.
    """
    if chosen is None or str(chosen).strip().lower() in OFF:
        return chosen
    if str(chosen).strip().lower() in (DEFAULT, DEFAULT_UNTRACKED):
        return DEFAULT if block_tracking == "tracked" else DEFAULT_UNTRACKED
    rule = rule_for(chosen)
    return chosen if rule is not None and rule.model.block_tracking == block_tracking else "none"


def learned_rule_factory(settings: Any) -> LearnedRule | None:
    """The learned rule of a site, from its ``settings.extra.get("model")`` (:func:`rule_for`)."""
    extra = getattr(settings, "extra", None) or {}
    return rule_for(extra.get("model"))


def model_setting(choice: str) -> str:
    """The stored form of a ``--model`` choice, its model loaded once to check it.

    ``"none"`` for the rules alone, :data:`DEFAULT` for the shipped model,
    else the model file's absolute path (cron runs from anywhere).

    Raises
    ------
    LearnedModelError
        When the model cannot be loaded: a bad model fails before any file.
    """
    choice = choice.strip()
    if choice.lower() in OFF:
        return "none"
    setting = DEFAULT if choice.lower() == DEFAULT else str(Path(choice).resolve())
    rule_for(setting)
    return setting
