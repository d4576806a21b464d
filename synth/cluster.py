"""Campaigns on dask.distributed: one task per sequence, the client writes every file.

The workers only simulate: each task returns its sequence's
:class:`~gprwarn.survey.Survey` (arrays of a few hundred kB) and the client,
the one process that owns the output directory, writes it atomically as it
arrives. So the workers need no shared filesystem, a file exists only whole
(written to a temporary file and renamed), and a sequence is written at most
once even when dask runs its task twice (a task retried after its worker
died). The connection and the running of tasks are :mod:`gprwarn.cluster`'s;
docs/CLUSTER.md says how to run a campaign across hosts.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from gprwarn.cluster import as_completed
from gprwarn.exceptions import SchedulerLost

if TYPE_CHECKING:
    from gprwarn.survey import Survey
    from synth.campaign import SequenceSpec


def simulate_task(spec: SequenceSpec) -> tuple[str, str | None, float, Survey | None]:
    """Run on a worker: simulate one sequence, return it without writing anything.

    Returns ``(name, error, seconds, survey)``; a simulation that raises
    becomes an error string (one failed sequence must not stop a campaign).
    """
    from synth.campaign import simulate_sequence

    start = time.perf_counter()
    try:
        survey = simulate_sequence(spec)
    except Exception as exc:
        return spec.name, f"{type(exc).__name__}: {exc}", time.perf_counter() - start, None
    return spec.name, None, time.perf_counter() - start, survey


def run_on_cluster(
    todo: Sequence[SequenceSpec],
    out: Path,
    *,
    scheduler: str,
    jobs: int,
    done: Callable[[tuple[str, str | None, float]], None],
) -> None:
    """Simulate ``todo`` on a dask cluster, writing each survey to ``out`` as it arrives.

    ``done((name, error, seconds))`` is called once per sequence, in
    completion order, after its file is written.

    Raises
    ------
    gprwarn.exceptions.DistributedMissing
        dask.distributed is not installed.
    gprwarn.exceptions.SchedulerLost
        The scheduler cannot be reached or went away; every file already
        written is whole, and a rerun skips them.
    """
    from synth.output import write

    written = 0
    try:
        for k, result, lost in as_completed(
            simulate_task, todo, scheduler=scheduler, jobs=jobs, name="synth"
        ):
            if lost is not None:  # KilledWorker: the task lost its worker too often
                name, error, seconds, survey = todo[k].name, str(lost), 0.0, None
            else:
                name, error, seconds, survey = result
            if survey is not None:
                write(survey, out / f"{name}.nc")
                written += 1
            done((name, error, seconds))
    except SchedulerLost as exc:
        raise SchedulerLost(
            f"{exc}: {written} of {len(todo)} sequences written to {out}, each whole; "
            "rerun to resume"
        ) from None
