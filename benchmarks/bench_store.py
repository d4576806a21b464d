"""The two store backends side by side: status, concurrent ingest, copy-store.

Run: ``python benchmarks/bench_store.py [--server URL] [--sites 1000] [--epochs 100]
[--files 40] [--copy-sites 100] [--repeat 5]``. The PostgreSQL side runs in a
database of its own on ``--server`` (default ``$GPRWARN_TEST_POSTGRES``, else
the local test server), created and dropped by the run. Prints one table;
each row gives SQLite's figure, PostgreSQL's, their ratio and the target:

- ``status``: ``gprwarn status`` on 1,000 sites x 100 epochs, wall time with
  start-up (median of ``--repeat``); the stores are filled through the store
  API with one real site's epochs, not by 100,000 ingests.
- ingest throughput: 4 ``gprwarn ingest`` processes at once, each on its own
  site (``--files`` one-epoch files each, founding included), against one
  process ingesting the same files of the 4 sites; epochs per second of wall.
- ``gprwarn copy-store`` of 100 sites x 100 epochs, wall, into an empty store
  of each backend (from the other backend's store), with ``history --json``
  of every site compared before and after.

Timings are noisy on a shared machine: the table also prints ``uptime``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import secrets
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.parse
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from click.testing import CliRunner
from monitor_sites import one_epoch, site_survey

from gprwarn.cli import main as gprwarn_main
from gprwarn.site.ingest import ingest_file
from gprwarn.store import FileRecord, open_store
from gprwarn.survey import write_survey

GPRWARN = [sys.executable, "-m", "gprwarn"]
DAY_NS = 86_400_000_000_000


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _wall(cmd: list[str], repeat: int, cpu: list[float] | None = None) -> float:
    """Median wall time of ``cmd``; its median CPU time (user + system) appended to ``cpu``."""
    times, cpus = [], []
    for _ in range(repeat):
        started, used = time.perf_counter(), _children_cpu()
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
        times.append(time.perf_counter() - started)
        cpus.append(_children_cpu() - used)
        if done.returncode not in (0, 1, 2):  # status exits with the worst level
            raise SystemExit(
                f"{' '.join(cmd)}: exit {done.returncode}: {done.stdout}{done.stderr}"
            )
    if cpu is not None:
        cpu.append(statistics.median(cpus))
    return statistics.median(times)


class Server:
    """A database of the run's own on the server, with a fresh schema per store."""

    def __init__(self, url: str):
        import psycopg

        self.admin = url
        self.name = f"gprwarn_bench_{secrets.token_hex(4)}"
        with psycopg.connect(url, autocommit=True) as conn:
            conn.execute(f'CREATE DATABASE "{self.name}"')
        parts = urllib.parse.urlsplit(url)
        self.url = urllib.parse.urlunsplit((parts.scheme, parts.netloc, f"/{self.name}", "", ""))

    def store(self) -> str:
        import psycopg

        schema = f"s_{secrets.token_hex(4)}"
        with psycopg.connect(self.url, autocommit=True) as conn:
            conn.execute(f'CREATE SCHEMA "{schema}"')
        return f"{self.url}?options={urllib.parse.quote(f'-csearch_path={schema}')}"

    def drop(self) -> None:
        import psycopg

        with psycopg.connect(self.admin, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{self.name}" WITH (FORCE)')


def _filler(root: Path) -> Callable[[str, int, int], float]:
    """Fills a store with sites x epochs through the store API; returns the seconds it took."""
    path = write_survey(
        site_survey(site_id="seed", convergence=np.linspace(0, 1, 20)), root / "s.nc"
    )
    with open_store(root / "seed.sqlite") as seed:
        ingest_file(seed, path)
        site = seed.get_site("seed")
        records = seed.epochs("seed")
    assert site is not None

    def fill(url: str, sites: int, epochs: int) -> float:
        started = time.perf_counter()
        with open_store(url) as store, store.transaction():
            for s in range(sites):
                name = f"site-{s:04d}"
                store.put_site(
                    type(site)(
                        name, site.reference_ns, site.region_ids, site.reference, site.settings
                    )
                )
                batch = []
                for e in range(epochs):
                    r = records[e % len(records)]
                    batch.append(
                        dataclasses.replace(
                            r,
                            site_id=name,
                            time_ns=site.reference_ns + e * DAY_NS,
                            digest=f"{name}-{e}",
                            source=f"/srv/gpr/{name}/{e:04d}.nc",
                            file_hash=f"{name}-{e}",
                            event=e,
                        )
                    )
                store.put_epochs(batch)
                store.record_files(
                    [
                        FileRecord(f"{name}-{e}", f"/srv/gpr/{name}/{e:04d}.nc", name, 1)
                        for e in range(epochs)
                    ]
                )
        return time.perf_counter() - started

    return fill


def _histories(url: str) -> dict[str, str]:
    runner = CliRunner()
    with open_store(url, read_only=True) as store:
        sites = store.site_ids()
    out = {}
    for site_id in sites:
        result = runner.invoke(gprwarn_main, ["history", "--db", url, site_id, "--json"])
        assert result.exit_code == 0, result.output
        out[site_id] = result.stdout
    return out


def _ingest_rate(db: str, dirs: list[Path], parallel: bool) -> tuple[float, float]:
    """Epochs per second of wall, and CPU ms per epoch (all processes, start-up included):
    one ``gprwarn ingest`` per directory at once, or one for all.

    Each site is founded first, untimed, by its event-0 file (the noise band of
    a new site costs seconds, once): the figure is the throughput of surveys
    arriving at existing sites, start-up of the processes included.
    """
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    founders = [str(sorted(d.iterdir())[0]) for d in dirs]
    subprocess.run([*GPRWARN, "ingest", "--db", db, "-q", *founders], env=env, check=True)
    n = sum(len(list(d.iterdir())) - 1 for d in dirs)
    commands = (
        [[*GPRWARN, "ingest", "--db", db, "-q", str(d)] for d in dirs]
        if parallel
        else [[*GPRWARN, "ingest", "--db", db, "-q", *map(str, dirs)]]
    )
    started, used = time.perf_counter(), _children_cpu()
    procs = [
        subprocess.Popen(c, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        for c in commands
    ]
    for p in procs:
        out, err = p.communicate()
        if p.returncode != 0:
            raise SystemExit(f"ingest failed ({p.returncode}): {out.decode()}{err.decode()}")
    elapsed, cpu = time.perf_counter() - started, _children_cpu() - used
    with open_store(db, read_only=True) as store:
        stored = sum(len(store.summaries(s)) for s in store.site_ids())
    assert stored == n + len(dirs), (stored, n)
    return n / elapsed, 1e3 * cpu / n


def _fmt(value: float) -> str:
    return f"{value:.3g}" if value < 100 else f"{value:,.0f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--server",
        default=os.environ.get("GPRWARN_TEST_POSTGRES")
        or "postgresql://postgres@127.0.0.1:5432/postgres",
    )
    parser.add_argument("--sites", type=int, default=1000)
    parser.add_argument("--epochs", type=int, default=100)
    parser.add_argument("--files", type=int, default=200, help="One-epoch files per ingest site.")
    parser.add_argument("--copy-sites", type=int, default=100)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    server = Server(args.server)
    rows: list[tuple[str, float, float, str, bool, bool]] = []
    notes: list[str] = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            root = Path(tmp)
            fill = _filler(root)

            # ---- status on sites x epochs
            lite, pg = str(root / "status.sqlite"), server.store()
            built = [fill(db, args.sites, args.epochs) for db in (lite, pg)]
            notes.append(
                f"filling {args.sites} x {args.epochs} through the store API: SQLite "
                f"{built[0]:.1f} s, PostgreSQL {built[1]:.1f} s"
            )
            status_cpu: list[float] = []
            status = [
                _wall([*GPRWARN, "status", "--db", db], args.repeat, status_cpu)
                for db in (lite, pg)
            ]
            bare = _wall([sys.executable, "-c", "pass"], args.repeat)
            notes.append(f"python -c pass: {bare:.3f} s")
            label = f"status, {args.sites:,} sites x {args.epochs} epochs (wall, s)"
            rows.append((label, *status, "< 0.5 s both", status[0] < 0.5, status[1] < 0.5))
            label = "status, the same, CPU time of the process (user + system, s)"
            rows.append((label, *status_cpu, "", True, True))

            # ---- ingest: 4 processes on 4 sites vs one process
            dirs = []
            for s in range(4):
                survey = site_survey(
                    site_id=f"i{s}", convergence=np.linspace(0, 0.5, args.files), seed=s
                )
                d = root / "ingest" / f"i{s}"
                for i in range(args.files):
                    write_survey(one_epoch(survey, i), d / f"{i:04d}.nc")
                dirs.append(d)
            one_run = [
                _ingest_rate(db, dirs, False) for db in (str(root / "one.sqlite"), server.store())
            ]
            four_run = [
                _ingest_rate(db, dirs, True) for db in (str(root / "four.sqlite"), server.store())
            ]
            one, four = [r[0] for r in one_run], [r[0] for r in four_run]
            n = 4 * (args.files - 1)
            rows.append(
                (
                    f"ingest, 1 process, 4 founded sites x {args.files - 1} files (epochs/s)",
                    *one,
                    "",
                    True,
                    True,
                )
            )
            rows.append(
                (f"ingest, 4 processes, 1 site each, {n} files (epochs/s)", *four, "", True, True)
            )
            for label, run in (("1 process", one_run), ("4 processes", four_run)):
                cpu = [r[1] for r in run]
                rows.append((f"ingest, {label}, CPU ms an epoch", *cpu, "", True, True))
            speedup = [four[i] / one[i] for i in range(2)]
            rows.append(
                (
                    "ingest, 4 processes / 1 process",
                    *speedup,
                    ">= 1.5 PostgreSQL",
                    True,
                    speedup[1] >= 1.5,
                )
            )

            # ---- copy-store of copy_sites x epochs, into each backend from the other
            sources = [str(root / "copy-source.sqlite"), server.store()]
            for db in sources:
                fill(db, args.copy_sites, args.epochs)
            before = [_histories(db) for db in sources]
            assert before[0] == before[1]  # the same records in both backends
            targets = [str(root / "copy-target.sqlite"), server.store()]
            copy = []
            for source, target in ((sources[1], targets[0]), (sources[0], targets[1])):
                started = time.perf_counter()
                done = subprocess.run(
                    [*GPRWARN, "copy-store", source, target], capture_output=True, text=True
                )
                copy.append(time.perf_counter() - started)
                if done.returncode != 0:
                    raise SystemExit(f"copy-store failed: {done.stderr}")
                notes.append(
                    done.stdout.strip().split(" from ")[0]
                    + f" into {'SQLite' if target == targets[0] else 'PostgreSQL'}"
                )
            same = [_histories(t) == before[0] for t in targets]
            label = (
                f"copy-store {args.copy_sites} sites x {args.epochs} epochs into (wall, s; "
                f"history --json the same: {'yes' if all(same) else 'NO'})"
            )
            rows.append(
                (label, *copy, "< 30 s both", copy[0] < 30 and same[0], copy[1] < 30 and same[1])
            )
    finally:
        server.drop()

    print(f"uptime: {subprocess.run(['uptime'], capture_output=True, text=True).stdout.strip()}")
    print(f"CPUs: {os.cpu_count()}")
    print()
    print("| measure | SQLite | PostgreSQL | PostgreSQL / SQLite | target | met |")
    print("|---|---|---|---|---|---|")
    for label, a, b, target, ok_a, ok_b in rows:
        met = "" if not target else ("yes" if ok_a and ok_b else "NO")
        print(f"| {label} | {_fmt(a)} | {_fmt(b)} | {b / a:.2f} | {target} | {met} |")
    print()
    for note in notes:
        print(f"- {note}")
    json.dumps(rows)  # plain numbers only


if __name__ == "__main__":
    main()
