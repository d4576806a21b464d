"""Worker processes that die with the process that started them.

``ingest --jobs N`` runs its files in ``forkserver`` workers. Left alone,
they outlive a parent killed with SIGKILL for good: each waits on a task
queue whose write end every worker holds a copy of, each keeps the fork
server alive (it exits when the last holder of its "alive" pipe is gone) and
the fork server and workers keep multiprocessing's resource tracker alive.
Two mechanisms end them, either of which suffices:

- a *lifeline*: a pipe whose only write end the parent holds. Every worker
  watches its read end in a thread and exits at once when it reads end of
  file, which the kernel gives when the parent closes the pipe or dies,
  however (portable; it is also how the parent aborts the workers on a
  second Ctrl-C);
- on Linux, ``prctl(PR_SET_PDEATHSIG, SIGKILL)``: the kernel kills a process
  when its parent dies, even while it is inside C code that holds the GIL.
  A worker's parent is the fork server, whose parent is the ingesting
  process, so the fork server asks for it too, when it imports this module
  as a preload (:func:`forkserver_environment`).

With the workers gone the fork server's "alive" pipe reads end of file and
it exits, and then the resource tracker. A worker killed in a transaction
leaves nothing half-written: the transaction never committed.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
from typing import Any

#: Set (to the parent's pid) in the environment the fork server starts with.
FORKSERVER_PARENT = "_GPRWARN_FORKSERVER_PARENT"
#: How a worker whose lifeline broke exits (128 + SIGPIPE's number: its parent is gone).
LIFELINE_EXIT = 141
_PR_SET_PDEATHSIG = 1


def die_with_parent() -> bool:
    """Ask the kernel to SIGKILL this process when its parent dies (Linux only).

    Returns
    -------
    bool
        Whether the kernel took the request.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return bool(libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0)
    except (OSError, AttributeError):
        return False


def hold_lifeline(lifeline: Any) -> threading.Thread:
    """Exit this process at once when ``lifeline`` (a read-only Connection) reads end of file.

    ``os._exit``, not ``sys.exit``: the main thread may be inside a transaction
    or a netCDF read; the transaction rolls back as for a killed process.
    """

    def watch() -> None:
        try:
            lifeline.poll(None)  # returns on data or end of file; the parent sends no data
        except (OSError, EOFError):
            pass
        os._exit(LIFELINE_EXIT)

    thread = threading.Thread(target=watch, name="gprwarn-lifeline", daemon=True)
    thread.start()
    return thread


def forkserver_environment() -> dict[str, str]:
    """The environment entry that makes a fork server started now die with this process."""
    return {FORKSERVER_PARENT: str(os.getpid())}


def _in_a_forkserver_of_ours() -> None:
    # Imported as a fork-server preload: only there is the parent the process that
    # set the variable. Anywhere else (the parent itself, a worker, a subprocess
    # that inherited the environment) this does nothing.
    parent = os.environ.get(FORKSERVER_PARENT)
    if parent is None or parent != str(os.getppid()):
        return
    if die_with_parent() and str(os.getppid()) != parent:
        os._exit(LIFELINE_EXIT)  # the parent died between the check and the request


_in_a_forkserver_of_ours()
