"""Real dask clusters for the tests: a LocalCluster, a scheduler and a worker as processes,
and a way to kill a worker in the middle of a task.

Real processes on 127.0.0.1 rather than stand-ins: a dask worker is another process, where
no monkeypatch reaches.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import dask
import distributed


@contextlib.contextmanager
def local_cluster(
    workers: int = 2, allowed_failures: int = 3
) -> Iterator[distributed.LocalCluster]:
    """A LocalCluster of single-threaded worker processes (dask's default retries: 3)."""
    with dask.config.set({"distributed.scheduler.allowed-failures": allowed_failures}):
        with distributed.LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=":0",  # not 8787: HTTP is served without a dashboard too
        ) as cluster:
            yield cluster


def dask_process(*args: str) -> subprocess.Popen:
    """``python -m ARGS`` (a dask scheduler or worker), its output thrown away."""
    return subprocess.Popen(
        [sys.executable, "-m", *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )


def wait_for(predicate, what: str, limit: float = 60.0) -> None:
    deadline = time.monotonic() + limit
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"gave up waiting for {what}")
        time.sleep(0.1)


@contextlib.contextmanager
def scheduler_and_worker(directory: Path) -> Iterator[tuple[str, subprocess.Popen]]:
    """A ``dask scheduler`` process and one single-threaded ``dask worker``: (address, the
    scheduler's process, for a test to kill). Both are killed on exit."""
    address_file = directory / "scheduler.json"
    scheduler = dask_process(
        "distributed.cli.dask_scheduler",
        "--host",
        "127.0.0.1",
        "--port",
        "0",
        "--no-dashboard",
        "--scheduler-file",
        str(address_file),
    )
    worker = None
    try:
        wait_for(address_file.exists, "the scheduler's address file")
        address = json.loads(address_file.read_text())["address"]
        worker = dask_process(
            "distributed.cli.dask_worker",
            address,
            "--nthreads",
            "1",
            "--no-dashboard",
            "--host",
            "127.0.0.1",
        )
        yield address, scheduler
    finally:
        for proc in (scheduler, worker):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()


def executing(dask_worker) -> list[str]:
    """Run on a worker: the keys of the tasks it is running now."""
    return [str(ts.key) for ts in dask_worker.state.tasks.values() if ts.state == "executing"]


def kill_a_busy_worker(address: str, killed: list[str], stop: threading.Event) -> None:
    """SIGKILL the process of the first worker seen running a task; record the task."""
    with distributed.Client(address, set_as_default=False) as client:
        while not stop.is_set() and not killed:
            for worker, keys in client.run(executing).items():
                if keys:
                    pid = client.run(os.getpid, workers=[worker])[worker]
                    killed.extend(keys)
                    os.kill(pid, signal.SIGKILL)
                    return
            stop.wait(0.05)


@contextlib.contextmanager
def killing_a_busy_worker(address: str) -> Iterator[list[str]]:
    """While the block runs, kill the first worker seen running a task; yields the keys it
    was running (filled in when it is killed)."""
    killed: list[str] = []
    stop = threading.Event()
    killer = threading.Thread(target=kill_a_busy_worker, args=(address, killed, stop))
    killer.start()
    try:
        yield killed
    finally:
        stop.set()
        killer.join()
