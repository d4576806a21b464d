"""Campaign throughput: one process, a process pool, and a dask LocalCluster, side by side.

Run: ``python benchmarks/bench_campaign.py [--sequences 8] [--blasts 12]`` (needs
``gprwarn[distributed]``). Simulates the same coarse campaign (blast sequences
only, the campaign's default 12 blasts) three times, one run each, into fresh
directories:

- ``--jobs 1``: one sequence after another in this process;
- ``--jobs 2``: the campaign's ProcessPoolExecutor of two processes;
- ``--scheduler local --jobs 2``: a LocalCluster of two single-threaded worker
  processes, the client writing every file;
- the same LocalCluster started before the clock does (``--scheduler
  tcp://...`` to it): the cluster's steady state, as on a cluster that serves
  many campaigns.

Wall times include starting the pool or the cluster (what a user waits for),
but for the last run.
CPU seconds per sequence add up this process and all its descendants (the
pool's or the cluster's workers): what the machine spent, less sensitive to
other users' load than the wall time.
Prints sequences per second, the ratios (targets: LocalCluster at least 0.9 x
``--jobs 2``, both about 2 x ``--jobs 1`` on two cores) and checks that the
campaigns hold the same arrays. What two workers could do at best with these
sequences is printed beside them, from the ``--jobs 1`` run's time of each: the
best split of them over two workers (every assignment tried), and the split a
pool makes (each sequence, in order, to the worker free first). Timings are
noisy on a shared machine: the table also prints the load average before and
after.

Then the scoring (``load_sequences``, what ``gprwarn evaluate`` and ``train``
spend their time on: ingest into a scratch store, noise band, barcodes) of the
files just simulated, the same four ways; it checks that every way gives the
same sites (the model's inputs bit for bit). ``--score DIR`` times the scoring
alone, of the campaign in DIR (the held-out ``build/campaigns/test``, say):
8 files score in seconds, too few to see more than the cluster's start.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import math
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from gprwarn.cluster import local_cluster
from gprwarn.formatting import markdown_table
from gprwarn.survey import read_survey
from synth.campaign import plan, run_campaign


def _load() -> str:
    with open("/proc/loadavg") as f:
        return " ".join(f.read().split()[:3])


def _cpu() -> float:
    """CPU seconds of this process and all its descendants, the dead ones included.

    The pool's workers are children of the forkserver, which outlives them; so
    besides the waited-for children (getrusage), every live descendant's own and
    reaped children's times are added (psutil comes with dask.distributed).
    """
    import psutil

    def total(times: Any) -> float:
        return times.user + times.system + times.children_user + times.children_system

    me = psutil.Process()
    seconds = total(me.cpu_times())
    for child in me.children(recursive=True):
        with contextlib.suppress(psutil.NoSuchProcess):
            seconds += total(child.cpu_times())
    return seconds


def _same(a: Path, b: Path) -> bool:
    names = sorted(p.name for p in a.glob("*.nc"))
    if names != sorted(p.name for p in b.glob("*.nc")):
        return False
    for name in names:
        x, y = read_survey(a / name), read_survey(b / name)
        if not (
            np.array_equal(x.positions, y.positions, equal_nan=True)
            and np.array_equal(x.block_ids, y.block_ids)
            and all(np.array_equal(x.truth[k], y.truth[k]) for k in x.truth)
        ):
            return False
    return True


def best_split(seconds: list[float], workers: int = 2) -> float:
    """The shortest makespan of these tasks over ``workers`` workers (every assignment)."""
    best = math.inf
    for owners in itertools.product(range(workers), repeat=len(seconds)):
        loads = [0.0] * workers
        for owner, t in zip(owners, seconds, strict=True):
            loads[owner] += t
        best = min(best, max(loads))
    return best


def in_order(seconds: list[float], workers: int = 2) -> float:
    """The makespan of the tasks given, in order, each to the worker free first."""
    free = [0.0] * workers
    for t in seconds:
        free[free.index(min(free))] += t
    return max(free)


RUNS = [
    ("--jobs 1", {"jobs": 1}),
    ("--jobs 2 (process pool)", {"jobs": 2}),
    ("--scheduler local --jobs 2 (LocalCluster)", {"jobs": 2, "scheduler": "local"}),
    ("a LocalCluster of 2, started beforehand", {"jobs": 2}),
]


@contextlib.contextmanager
def way(label: str, kwargs: dict[str, Any]) -> Iterator[dict[str, Any]]:
    """The keywords of one of :data:`RUNS`; the last one's LocalCluster is started here,
    before the caller's clock, and closed after it."""
    if label != RUNS[-1][0]:
        yield kwargs
        return
    with local_cluster(2) as cluster:
        yield {**kwargs, "scheduler": cluster.scheduler_address}


def scoring(files: list[str]) -> str:
    """Score ``files`` the four ways of :data:`RUNS`, checked alike; the table."""
    from gprwarn.learn.dataset import load_sequences

    rates: dict[str, float] = {}
    inputs: dict[str, list[bytes]] = {}
    for label, kwargs in RUNS:
        with way(label, kwargs) as run_kwargs:
            start = time.perf_counter()
            sites = load_sequences(files, **run_kwargs)
            seconds = time.perf_counter() - start
        rates[label] = len(files) / seconds
        inputs[label] = [s.site_id.encode() + s.inputs(2).tobytes() for s in sites]
        print(f"scoring, {label}: {seconds:.1f} s", flush=True)
    same = all(inputs[label] == inputs[RUNS[0][0]] for label in inputs)
    print(f"same sites and inputs all four ways: {same}")
    if not same:
        sys.exit(1)
    one, pool = rates[RUNS[0][0]], rates[RUNS[1][0]]
    rows = [
        [label, f"{rate:.2f}", f"{1 / rate:.2f}", f"{rate / one:.2f}",
         f"{rate / pool:.2f}" if k >= 2 else ""]
        for k, (label, rate) in enumerate(rates.items())
    ]  # fmt: skip
    return markdown_table(["run", "files/s", "wall s/file", "x --jobs 1", "x --jobs 2"], rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequences", type=int, default=8)
    parser.add_argument("--blasts", type=int, default=12)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--score",
        type=Path,
        default=None,
        help="time the scoring alone, of the campaign in this directory",
    )
    args = parser.parse_args()
    if args.score is not None:
        files = sorted(args.score.glob("*.nc"))
        print(f"scoring {len(files)} files of {args.score}; load {_load()}")
        print(scoring([str(p) for p in files]))
        print(f"load average after: {_load()}; cores: {os.cpu_count()}")
        return
    specs = plan(args.sequences, seed=args.seed, blasts=args.blasts, quiet_fraction=0.0)
    load_before = _load()
    print(f"{len(specs)} coarse sequences of {args.blasts} blasts; load {load_before}")
    rates: dict[str, float] = {}
    cpu: dict[str, float] = {}
    dirs: dict[str, Path] = {}
    one_by_one: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="bench-campaign-") as tmp:
        for label, kwargs in RUNS:
            out = Path(tmp) / str(len(dirs))
            with way(label, kwargs) as run_kwargs:
                start, cpu_start = time.perf_counter(), _cpu()
                failed = run_campaign(
                    specs,
                    out,
                    on_done=(lambda name, _e, t, *_: one_by_one.setdefault(name, t))
                    if label == RUNS[0][0]
                    else None,
                    **run_kwargs,
                )
                seconds = time.perf_counter() - start
            cpu[label] = (_cpu() - cpu_start) / len(specs)
            if failed:
                sys.exit(f"{label}: sequences failed: {failed}")
            rates[label] = len(specs) / seconds
            dirs[label] = out
            print(f"{label}: {seconds:.1f} s", flush=True)
        labels = [label for label, _ in RUNS]
        same = all(_same(dirs[labels[0]], dirs[k]) for k in labels[1:])
        scored = sorted(dirs[labels[0]].glob("*.nc"))
        score_table = scoring([str(p) for p in scored])
    one, pool = rates[labels[0]], rates[labels[1]]
    rows = [
        [label, f"{rates[label]:.3f}", f"{1 / rates[label]:.1f}", f"{cpu[label]:.1f}",
         f"{rates[label] / one:.2f}", f"{rates[label] / pool:.2f}" if k >= 2 else ""]
        for k, label in enumerate(labels)
    ]  # fmt: skip
    times = [one_by_one[s.name] for s in specs]
    total = sum(times)
    for label, makespan in (
        ("two workers at best (the best split of the --jobs 1 times)", best_split(times)),
        ("two workers in order (each to the worker free first)", in_order(times)),
    ):
        rows.append([label, f"{len(specs) / makespan:.3f}", f"{makespan / len(specs):.1f}",
                     "", f"{total / makespan:.2f}", ""])  # fmt: skip
    print()
    header = ["run", "sequences/s", "wall s/sequence", "CPU s/sequence"]
    print(markdown_table([*header, "x --jobs 1", "x --jobs 2"], rows))
    print()
    print(f"load average before / after: {load_before} / {_load()}; cores: {os.cpu_count()}")
    print(f"--jobs 1 seconds per sequence: {' '.join(f'{t:.1f}' for t in times)}")
    print(f"same arrays in all {len(labels)} campaigns: {same}")
    print()
    print(f"scoring the {len(scored)} files above")
    print(score_table)
    if not same:
        sys.exit(1)


if __name__ == "__main__":
    main()
