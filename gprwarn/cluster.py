"""Work on dask.distributed: one connection, one way of running many tasks.

``--scheduler ADDRESS`` (a running scheduler, ``tcp://host:8786``) or
``--scheduler local`` (a LocalCluster of ``--jobs`` worker processes) sends a
command's many independent tasks to a dask cluster: a campaign's simulations
(:mod:`synth.cluster`), the scoring of its files (``gprwarn evaluate``,
:func:`gprwarn.learn.dataset.load_sequences`). The tasks are pure: they
return their result and write nothing, so dask may run one twice (after its
worker died) and the caller, the one process that owns the outputs, decides
what is kept. docs/CLUSTER.md says how to run across hosts.

dask.distributed is an optional extra (``pip install 'gprwarn[distributed]'``);
nothing imports it until a scheduler is asked for.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import uuid
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import CancelledError
from typing import Any

from gprwarn.exceptions import DistributedMissing, SchedulerLost, TaskLost

#: What a client's calls raise when its scheduler cannot be reached. On Python 3.10
#: asyncio's timeout is not the built-in TimeoutError (they are one class from 3.11),
#: and the floor dask raises asyncio's when a scheduler has gone.
_UNREACHABLE = (OSError, TimeoutError, asyncio.TimeoutError)

#: How many times a task may lose its worker (killed, out of memory, host gone)
#: before the scheduler gives it up; dask's own default, stated so a local
#: cluster gets it whatever the user's dask config says. A remote scheduler
#: uses its own setting (docs/CLUSTER.md).
ALLOWED_FAILURES = 3

#: How long to wait for a remote scheduler to answer before giving up (s).
CONNECT_TIMEOUT = 30

#: Tasks kept submitted per worker thread. A task's arguments wait on the
#: scheduler until it runs (a survey file to score is a few hundred kB), so
#: a campaign of thousands is fed in as tasks finish rather than all at once;
#: two per thread keeps every worker busy meanwhile.
TASKS_PER_THREAD = 2

INSTALL_HINT = "--scheduler needs dask.distributed: pip install 'gprwarn[distributed]'"


@contextlib.contextmanager
def _quiet_distributed() -> Iterator[None]:
    """Keep dask's own log records (worker restarts, reconnect tracebacks) off stderr.

    The commands report what matters themselves, in one line each: a failed
    task, a lost scheduler.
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

    netCDF/HDF5 is not thread-safe, and one thread per process also keeps
    numpy from fighting itself for cores. The workers run without dask's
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
            # The scheduler serves HTTP (health, metrics) even without a dashboard, on
            # 8787 unless told: a port of the system's choosing never meets another's.
            dashboard_address=":0",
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

    The client is not made dask's default scheduler: the caller's own dask
    work (xarray asks dask for its scheduler when it writes netCDF) must not
    find a closed client there afterwards.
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
        except (*_UNREACHABLE, ValueError) as exc:
            raise SchedulerLost(f"cannot reach the dask scheduler at {scheduler}: {exc}") from None
        try:
            yield client
        finally:
            # A client whose scheduler is gone would otherwise retry the connection.
            client.close(timeout=5)


def as_completed(
    function: Callable[[Any], Any],
    items: Iterable[Any],
    *,
    scheduler: str,
    jobs: int,
    name: str,
) -> Iterator[tuple[int, Any, BaseException | None]]:
    """Run ``function(item)`` for every item on a dask cluster; yield as each finishes.

    Yields ``(index, result, error)`` in completion order: ``index`` is the
    item's place in ``items``, ``error`` the exception the task raised (its
    own type), or a :class:`TaskLost` when it lost its worker more often than
    the scheduler allows; ``result`` is None then. ``items`` is read lazily,
    :data:`TASKS_PER_THREAD` tasks per worker thread ahead.

    Parameters
    ----------
    scheduler, jobs
        As :func:`connect` takes them.
    name
        What the tasks are, for their dask keys (``NAME-INDEX-RUN``, unique
        to this run on a shared scheduler) and the dashboard.

    Raises
    ------
    DistributedMissing
        dask.distributed is not installed.
    SchedulerLost
        The scheduler cannot be reached, or went away; the tasks still out
        are lost, what was yielded stands.
    """
    distributed = require_distributed()
    with connect(scheduler, jobs) as client:
        run = uuid.uuid4().hex[:8]
        pending = enumerate(items)
        index: dict[str, int] = {}

        def submit(batch: Iterable[tuple[int, Any]]) -> list[Any]:
            futures = []
            for k, item in batch:
                key = f"{name}-{k}-{run}"
                index[key] = k
                futures.append(client.submit(function, item, key=key, pure=False))
            return futures

        lost = f"lost the dask scheduler at {scheduler}"

        def room() -> int:
            # A client that has lost its scheduler would wait CONNECT_TIMEOUT to be told.
            if client.status != "running":
                raise SchedulerLost(lost)
            try:
                threads = sum(client.nthreads().values())
            except _UNREACHABLE:
                raise SchedulerLost(lost) from None
            return max(TASKS_PER_THREAD * threads, 2) - len(index)

        done = distributed.as_completed(
            submit(itertools.islice(pending, room())), loop=client.loop
        )
        for future in done:
            k = index.pop(future.key)
            outcome: tuple[int, Any, BaseException | None]
            try:
                outcome = k, future.result(), None
            except CancelledError:  # the client cancels every future when the scheduler goes
                raise SchedulerLost(lost) from None
            except distributed.KilledWorker as exc:
                outcome = k, None, TaskLost(f"{type(exc).__name__}: {exc}")
            except Exception as exc:  # the task's own error, raised again here
                outcome = k, None, exc
            future.release()
            yield outcome
            for more in submit(itertools.islice(pending, max(room(), 0))):
                done.add(more)
