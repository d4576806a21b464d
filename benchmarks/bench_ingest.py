"""User-facing speed of the monitoring core: status, one epoch's ingest, a batch of files.

Run: ``python benchmarks/bench_ingest.py [--files 1000] [--repeat 5] [--epoch-only]``
(``--epoch-only``: the one-epoch rows alone, tracked and untracked). Prints one
table; every row sets our figure beside a reference measured in the same run
and gives the ratio:

- ``status``: ``gprwarn status`` on a store of 100 sites x 100 epochs, wall
  time with start-up, against the bare interpreter start-up (``python -c pass``)
  and against ``gprwarn --version`` (click + the lazy group); ``status
  --openmetrics`` and ``export-metrics`` (the same rows as Prometheus text,
  the latter written atomically with fsync) against plain ``status``.
- one epoch: ``ingest_file`` of a one-epoch, 42-block region file into an
  existing site, in-process (start-up excluded), against the same epoch with
  dense ripser on the full distance matrix in place of our barcodes (the naive
  reference; its answer is identical for 42 blocks, checked below). Without
  the site's forecast, which ingest makes after the commit: the next rows set
  the same ingest with its forecast beside it, in wall time and in the time
  the write lock is held (the forecast's own transaction included), over
  histories of 3 to 41 epochs (median 22).
- one untracked epoch: the same, from files without block identities
  (``block_tracking = "none"``, slots shuffled by ``synth.untracked``), against
  the tracked epoch's figure of the same run.
- batch: 1,000 one-epoch files (10 sites x 100 epochs) with ``--jobs 2``
  against ``--jobs 1``, and the re-run of the same batch, where every file is
  recognised by its hash and nothing is recomputed.

Timings are noisy on a shared machine: the table also prints ``uptime``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from monitor_sites import one_epoch, site_survey

from gprwarn.core import WarningSettings
from gprwarn.site.ingest import ingest_file, ingest_paths
from gprwarn.store import open_store
from gprwarn.survey import write_survey
from synth.untracked import without_identities


def _wall(cmd: list[str], repeat: int, env: dict | None = None) -> float:
    times = []
    for _ in range(repeat):
        started = time.perf_counter()
        subprocess.run(cmd, capture_output=True, env=env, check=False)
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def _status_store(root: Path, sites: int, epochs: int) -> Path:
    """A store of sites x epochs, filled through the store API from one real site's epochs."""
    seed_db = root / "seed.sqlite"
    path = write_survey(
        site_survey(site_id="seed", convergence=np.linspace(0, 1, 20)), root / "s.nc"
    )
    with open_store(seed_db) as seed:
        ingest_file(seed, path)
        site = seed.get_site("seed")
        records = seed.epochs("seed")
    db = root / "status.sqlite"
    with open_store(db) as store, store.transaction():
        for s in range(sites):
            name = f"site-{s:03d}"
            store.put_site(
                type(site)(name, site.reference_ns, site.region_ids, site.reference, site.settings)
            )
            batch = []
            for e in range(epochs):
                r = records[e % len(records)]
                batch.append(
                    dataclasses.replace(
                        r,
                        site_id=name,
                        time_ns=site.reference_ns + e * 86_400_000_000_000,
                        digest=f"{name}-{e}",
                        file_hash=f"{name}-{e}",
                        event=e,
                        truth={},
                        movement={},
                    )
                )
            store.put_epochs(batch)
    return db


def _lock_timer(store: Any) -> list[float]:
    """Times every write transaction of ``store`` takes from then on (seconds, appended)."""
    held: list[float] = []
    transaction = store.transaction

    @contextmanager
    def timed(*args: Any, **kwargs: Any) -> Iterator[None]:
        started = math.inf
        try:
            with transaction(*args, **kwargs):
                started = time.perf_counter()  # the lock is taken at the transaction's start
                yield
        finally:  # after the commit, which releases it
            held.append(max(time.perf_counter() - started, 0.0))

    store.transaction = timed
    return held


def _dense_barcodes(points: np.ndarray, maxdim: int = 1) -> list[np.ndarray]:
    from ripser import ripser
    from scipy.spatial.distance import pdist, squareform

    return ripser(squareform(pdist(points)), distance_matrix=True, maxdim=maxdim)["dgms"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--files", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument(
        "--epoch-only", action="store_true", help="only the one-epoch rows (tracked, untracked)"
    )
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)

        # ---- status
        if not args.epoch_only:
            db = _status_store(root, 100, 100)
            gprwarn = [sys.executable, "-m", "gprwarn"]
            status = _wall([*gprwarn, "status", "--db", str(db)], args.repeat)
            bare = _wall([sys.executable, "-c", "pass"], args.repeat)
            version = _wall([*gprwarn, "--version"], args.repeat)
            rows.append(
                (
                    "status, 100 sites x 100 epochs (wall, s)",
                    status,
                    "python -c pass",
                    bare,
                    "< 0.5",
                )
            )
            rows.append(("status (wall, s)", status, "gprwarn --version", version, "< 0.5"))
            metrics = _wall([*gprwarn, "status", "--openmetrics", "--db", str(db)], args.repeat)
            rows.append(
                ("status --openmetrics (wall, s)", metrics, "gprwarn status", status, "< 0.5")
            )
            prom = root / "gprwarn.prom"
            export = _wall([*gprwarn, "export-metrics", "--db", str(db), str(prom)], args.repeat)
            rows.append(("export-metrics (wall, s)", export, "gprwarn status", status, "< 0.5"))

        # ---- one epoch into an existing site, in-process
        # What `gprwarn ingest` gives a new site: the rules and the shipped model.
        settings = WarningSettings(extra={"model": "default"})
        n_one = 40
        survey = site_survey(site_id="one", convergence=np.linspace(0, 0.5, n_one + 1))
        files = [
            write_survey(one_epoch(survey, i), root / "one" / f"{i:03d}.nc")
            for i in range(n_one + 1)
        ]

        untracked_files = [
            write_survey(
                without_identities(one_epoch(survey, i), seed=i), root / "u" / f"{i:03d}.nc"
            )
            for i in range(n_one + 1)
        ]

        def timed(
            db_name: str, files: list[Path] = files, forecast: bool = False
        ) -> tuple[float, float, float]:
            with open_store(root / db_name) as store:
                locked = _lock_timer(store)
                for f in files[:2]:  # creates the site, warms imports and caches
                    ingest_file(store, f, settings=settings, forecast=forecast)
                walls, cpus, holds = [], [], []
                for f in files[2:]:
                    locked.clear()
                    started, cpu = time.perf_counter(), time.process_time()
                    result = ingest_file(store, f, settings=settings, forecast=forecast)
                    walls.append(time.perf_counter() - started)
                    cpus.append(time.process_time() - cpu)
                    holds.append(sum(locked))
                    assert result.stored == 1, result.line()
            return statistics.median(walls), statistics.median(cpus), statistics.median(holds)

        ours = timed("one.sqlite")
        with_forecast = timed("forecast.sqlite", forecast=True)
        import gprwarn.topology as topology

        original = topology.barcodes
        topology.barcodes = _dense_barcodes  # the naive reference, same everything else
        try:
            dense = timed("dense.sqlite")
        finally:
            topology.barcodes = original
        with open_store(root / "one.sqlite") as a, open_store(root / "dense.sqlite") as b:
            la = np.array([s.features["h1_longest_length"] for s in a.summaries("one")])
            lb = np.array([s.features["h1_longest_length"] for s in b.summaries("one")])
        gap = float(np.max(np.abs(la - lb)))
        label = f"ingest one 42-block epoch, wall (ms; |dL| vs dense {gap:.0e} m)"
        rows.append((label, 1e3 * ours[0], "dense ripser", 1e3 * dense[0], "< 20"))
        label = "ingest one 42-block epoch, CPU time (ms)"
        rows.append((label, 1e3 * ours[1], "dense ripser", 1e3 * dense[1], "< 20"))
        label = "ingest one epoch and forecast its site after the commit, wall (ms)"
        rows.append((label, 1e3 * with_forecast[0], "no forecast", 1e3 * ours[0], ""))
        label = "ingest one epoch and forecast its site after the commit, CPU time (ms)"
        rows.append((label, 1e3 * with_forecast[1], "no forecast", 1e3 * ours[1], ""))
        label = "write lock held per epoch, forecast included (ms)"
        rows.append((label, 1e3 * with_forecast[2], "no forecast", 1e3 * ours[2], "+ < 20"))
        # Untracked: the region chosen again among all the epoch's blocks, no movement.
        loose = timed("untracked.sqlite", untracked_files)
        label = "ingest one untracked 42-block epoch, wall (ms)"
        rows.append((label, 1e3 * loose[0], "tracked epoch", 1e3 * ours[0], "< 20"))
        label = "ingest one untracked 42-block epoch, CPU time (ms)"
        rows.append((label, 1e3 * loose[1], "tracked epoch", 1e3 * ours[1], "< 20"))
        if args.epoch_only:
            _print(rows)
            return

        # ---- a batch of files
        per_site = args.files // 10
        batch = root / "batch"
        for s in range(10):
            sv = site_survey(site_id=f"b{s}", convergence=np.linspace(0, 1.0, per_site), seed=s)
            for i in range(per_site):
                write_survey(one_epoch(sv, i), batch / f"b{s}" / f"{i:04d}.nc")
        n_files = 10 * per_site

        def batch_rate(jobs: int, name: str) -> tuple[float, float]:
            started, cpu = time.perf_counter(), time.process_time()
            results = ingest_paths(root / name, [batch], jobs=jobs, settings=settings)
            elapsed, cpu = time.perf_counter() - started, time.process_time() - cpu
            assert sum(r.stored for r in results) == n_files
            return n_files / elapsed, cpu / n_files

        two, _ = batch_rate(2, "jobs2.sqlite")
        one, cpu_per_file = batch_rate(1, "jobs1.sqlite")
        label = f"batch of {n_files} files, --jobs 2 (epochs/s)"
        rows.append((label, two, "--jobs 1", one, ">= 50"))
        # What two idle cores would do: the batch is CPU-bound, file by file.
        label = f"--jobs 2 bound by CPU time, {1e3 * cpu_per_file:.1f} ms/file (epochs/s)"
        rows.append((label, 2 / cpu_per_file, "--jobs 1", one, ">= 50"))
        started = time.perf_counter()
        again = ingest_paths(root / "jobs1.sqlite", [batch], jobs=1, settings=settings)
        rerun = n_files / (time.perf_counter() - started)
        assert all(r.status == "unchanged" for r in again)
        rows.append(
            ("re-run, unchanged files skipped by hash (files/s)", rerun, "first --jobs 1", one, "")
        )

    _print(rows)


def _print(rows: list[tuple[str, float, str, float, str]]) -> None:
    load = os.getloadavg()
    print(
        f"bench_ingest: {time.strftime('%Y-%m-%d %H:%M:%S')}, load average "
        f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores"
    )
    print(f"{'measure':<66} {'ours':>9} {'reference':>20} {'ref':>9} {'ratio':>7} {'target':>7}")
    for name, value, ref_name, ref, target in rows:
        print(
            f"{name:<66} {value:>9.3f} {ref_name:>20} {ref:>9.3f} {value / ref:>7.2f} {target:>7}"
        )


if __name__ == "__main__":
    main()
