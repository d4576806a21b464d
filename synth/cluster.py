"""Campaigns on dask.distributed: one task per sequence, the client writes every file.

The workers only simulate: each task returns its sequence's
:class:`~gprwarn.survey.Survey` (arrays of a few hundred kB) and the client,
the one process that owns the output directory, writes it atomically as it
arrives. So the workers need no shared filesystem, a file exists only whole
(written to a temporary file and renamed), and a sequence is written at most
once even when dask runs its task twice (a task retried after its worker
died). docs/CLUSTER.md says how to run a campaign across hosts.

dask.distributed is an optional extra (``pip install 'gprwarn[distributed]'``);
this module imports it only when a campaign asks for a scheduler.
"""

from __future__ import annotations

import contextlib
import logging
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import CancelledError
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from gprwarn.survey import Survey
    from synth.campaign import SequenceSpec

#: How many times a task may lose its worker (killed, out of memory, host gone)
#: before the scheduler gives it up; dask's own default, stated so a local
#: cluster gets it whatever the user's dask config says. A remote scheduler
#: uses its own setting (docs/CLUSTER.md).
ALLOWED_FAILURES = 3

#: How long to wait for a remote scheduler to answer before giving up (s).
CONNECT_TIMEOUT = 30

INSTALL_HINT = "--scheduler needs dask.distributed: pip install 'gprwarn[distributed]'"


class DistributedMissing(RuntimeError):
    """A scheduler was asked for but dask.distributed is not installed."""


class SchedulerLost(RuntimeError):
    """The scheduler could not be reached, or went away during the campaign."""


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


@contextlib.contextmanager
def _quiet_distributed() -> Iterator[None]:
    """Keep dask's own log records (worker restarts, reconnect tracebacks) off stderr.

    The campaign reports what matters itself, in one line each: a failed
    sequence, a lost scheduler.
    """
    # dask's config gives several of its loggers (distributed.client, ...) levels of their
    # own, so the parent's level alone would not hold them.
    loggers = [logging.getLogger("distributed")] + [
        logger
        for name, logger in list(logging.root.manager.loggerDict.items())
        if name.startswith("distributed.") and isinstance(logger, logging.Logger)
    ]
    levels = [logger.level for logger in loggers]
    for logger in loggers:
        logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for logger, level in zip(loggers, levels, strict=True):
            logger.setLevel(level)


def require_distributed() -> Any:
    """The ``distributed`` module, or :class:`DistributedMissing` saying what to install."""
    try:
        import distributed
    except ImportError:
        raise DistributedMissing(INSTALL_HINT) from None
    return distributed


@contextlib.contextmanager
def local_cluster(jobs: int) -> Iterator[Any]:
    """A LocalCluster of ``jobs`` single-threaded worker processes, closed on exit.

    netCDF/HDF5 is not thread-safe, and one thread per process also keeps the
    DEM's numpy from fighting itself for cores. The workers run without dask's
    statistical profiler: it samples every task thread's stack every 10 ms,
    taking the GIL from a DEM step of many small numpy calls each time
    (docs/CLUSTER.md says how to do the same for workers of one's own).
    """
    distributed = require_distributed()
    import dask

    with (
        _quiet_distributed(),
        dask.config.set(
            {
                "distributed.scheduler.allowed-failures": ALLOWED_FAILURES,
                "distributed.worker.profile.enabled": False,
            }
        ),
    ):
        cluster = distributed.LocalCluster(
            n_workers=jobs,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.CRITICAL,
        )
        try:
            yield cluster
        finally:
            cluster.close()


@contextlib.contextmanager
def connect(scheduler: str, jobs: int) -> Iterator[Any]:
    """A :class:`distributed.Client` of ``scheduler``: an address, or ``local``.

    ``local`` starts a :func:`local_cluster` of ``jobs`` workers for the
    client's lifetime.

    The client is not made dask's default scheduler: a campaign is a library
    call, and the caller's own dask work (xarray asks dask for its scheduler
    when it writes netCDF) must not find a closed client there afterwards.
    """
    distributed = require_distributed()
    if scheduler == "local":
        with local_cluster(jobs) as cluster, _quiet_distributed():
            with distributed.Client(cluster, set_as_default=False) as client:
                yield client
        return
    with _quiet_distributed():
        try:
            client = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise SchedulerLost(f"cannot reach the dask scheduler at {scheduler}: {exc}") from None
        try:
            yield client
        finally:
            # A client whose scheduler is gone would otherwise retry the connection.
            client.close(timeout=5)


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
    DistributedMissing
        dask.distributed is not installed.
    SchedulerLost
        The scheduler cannot be reached or went away; every file already
        written is whole, and a rerun skips them.
    """
    from synth.output import write

    with connect(scheduler, jobs) as client:
        distributed = require_distributed()
        run = uuid.uuid4().hex[:8]  # keys unique to this run on a shared scheduler
        names = {f"synth-{spec.name}-{run}": spec.name for spec in todo}
        futures = [
            client.submit(simulate_task, spec, key=key, pure=False)
            for key, spec in zip(names, todo, strict=True)
        ]
        written = 0
        for future in distributed.as_completed(futures, loop=client.loop):
            try:
                name, error, seconds, survey = future.result()
            except CancelledError:  # the client cancels every future when the scheduler goes
                raise SchedulerLost(
                    f"lost the dask scheduler at {scheduler}: {written} of {len(todo)} "
                    f"sequences written to {out}, each whole; rerun to resume"
                ) from None
            except Exception as exc:  # KilledWorker: the task lost its worker too often
                name = names[future.key]
                error, seconds, survey = f"{type(exc).__name__}: {exc}", 0.0, None
            if survey is not None:
                write(survey, out / f"{name}.nc")
                written += 1
            future.release()
            done((name, error, seconds))
