"""Untracked surveys: the same epochs with every block identity removed.

GPR interpretations often give no block correspondence from survey to
survey: each survey's picks are made afresh. :func:`without_identities` turns
a tracked survey into such a file (``block_tracking = "none"``,
docs/SURVEY_FORMAT.md): in every epoch the detected blocks are dealt into
slots in a random order, the empty slots at the end, so that a column means
nothing from one epoch to the next. The positions, times, uncertainties and
ground truth are the tracked file's.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from gprwarn.survey import Survey


def without_identities(survey: Survey, seed: int) -> Survey:
    """The survey with its block identities dropped and each epoch's slots shuffled.

    Parameters
    ----------
    survey
        A tracked survey.
    seed
        Seeds the generator of the shuffles, so the file is reproducible.

    Returns
    -------
    Survey
        ``block_tracking = "none"``; as many slots as the fullest epoch
        detected blocks, slot ids ``0, 1, ...``; each epoch's detected blocks
        in the first slots in an order drawn afresh, NaN after them. The seed
        is recorded in the ``synth_untracked_seed`` attribute.
    """
    rng = np.random.default_rng(seed)
    detected = np.asarray(np.isfinite(survey.positions).all(axis=2), dtype=bool)
    slots = max(int(detected.sum(axis=1).max()), 1)
    positions = np.full((survey.n_epochs, slots, survey.dims), np.nan)
    sigma = None if survey.sigma is None else np.full((survey.n_epochs, slots), np.nan)
    for epoch in range(survey.n_epochs):
        rows = rng.permutation(np.nonzero(detected[epoch])[0])
        positions[epoch, : len(rows)] = survey.positions[epoch, rows]
        if sigma is not None and survey.sigma is not None:
            sigma[epoch, : len(rows)] = survey.sigma[epoch, rows]
    return dataclasses.replace(
        survey,
        block_ids=np.arange(slots, dtype=np.int64),
        positions=positions,
        sigma=sigma,
        block_tracking="none",
        attrs={**survey.attrs, "synth_untracked_seed": int(seed)},
    )
