"""Scoring on a real dask cluster: the same sites as on this machine, a killed worker, a lost
scheduler, and one line for every way a cluster can fail a command.

The files are real: a tiny synth campaign (coarse scene, one blast, two-epoch quiet sites)
and a ring site split across two files, which must be ingested together on one worker.
"""

from __future__ import annotations

import dataclasses
import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import dask
import numpy as np
import pytest
from click.testing import CliRunner
from dask_clusters import killing_a_busy_worker, local_cluster, scheduler_and_worker, wait_for
from monitor_sites import epochs_of, site_survey

from gprwarn.cli import main
from gprwarn.cluster import TASKS_PER_THREAD, as_completed
from gprwarn.core import WarningSettings
from gprwarn.exceptions import SchedulerLost, TaskLost
from gprwarn.learn.dataset import SiteSequence, load_sequences
from gprwarn.survey import write_survey
from synth import campaign as cp

ROOT = Path(__file__).resolve().parent.parent
BROKEN = ROOT / "tests" / "data" / "broken"
FAST = WarningSettings(noise_samples=16)
#: A noise band of many draws: a site's task takes about a second, long enough for a test
#: to catch its worker at it (with FAST's 0.1 s it could be missed).
SLOW = WarningSettings(noise_samples=1000)


@pytest.fixture(scope="module")
def cluster():
    with local_cluster(2) as c:
        yield c


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> list[str]:
    """A tiny campaign's files, then the two files of one ring site (its first founds it)."""
    out = tmp_path_factory.mktemp("campaign")
    assert cp.run_campaign(cp.plan(3, seed=5, blasts=1, quiet_epochs=2), out) == {}
    ring = site_survey(site_id="ring", convergence=[0.0, 0.0, 0.1, 0.4, 0.9], seed=1)
    write_survey(epochs_of(ring, slice(0, 3)), out / "ring-a.nc")
    write_survey(epochs_of(ring, slice(3, 5)), out / "ring-b.nc")
    campaign = sorted(str(p) for p in out.glob("seq*.nc")) + sorted(
        str(p) for p in out.glob("quiet*.nc")
    )
    return [*campaign, str(out / "ring-a.nc"), str(out / "ring-b.nc")]


@pytest.fixture(scope="module")
def here(files) -> list[SiteSequence]:
    """The sites as this machine gives them, one process."""
    return load_sequences(files, settings=FAST)


def canonical(value: Any) -> Any:
    """A value with its arrays as (dtype, shape, bytes) and dataclasses as dicts: == is exact."""
    if isinstance(value, np.ndarray):
        return (value.dtype.str, value.shape, value.tobytes())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: canonical(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {k: canonical(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [canonical(v) for v in value]
    if isinstance(value, float) and np.isnan(value):
        return "nan"
    return value


def assert_same_sites(a: list[SiteSequence], b: list[SiteSequence]) -> None:
    assert [s.site_id for s in a] == [s.site_id for s in b]
    for left, right in zip(a, b, strict=True):
        assert canonical(left) == canonical(right), left.site_id
        for version in (1, 2):  # what training and evaluation read of them
            assert left.inputs(version).tobytes() == right.inputs(version).tobytes()


def test_tasks_come_back_once_each_with_their_own_errors_and_are_fed_in_as_others_finish(
    cluster,
):
    pulled = []

    def items():  # int() of each: a builtin, so the workers need none of this module
        for k in range(12):
            pulled.append(k)
            yield "seven" if k == 7 else str(k)

    seen: dict[int, Any] = {}
    for k, result, error in as_completed(
        int, items(), scheduler=cluster.scheduler_address, jobs=2, name="test"
    ):
        # never more out than the window: two worker threads, TASKS_PER_THREAD each
        assert len(pulled) - len(seen) <= TASKS_PER_THREAD * 2
        seen[k] = error if error is not None else result
    assert sorted(seen) == list(range(12))
    for k, value in seen.items():
        if k == 7:  # the task's own error, its own type
            assert isinstance(value, ValueError) and "'seven'" in str(value)
        else:
            assert value == k


def test_a_cluster_gives_the_sites_this_machine_gives(files, here, cluster):
    assert {s.site_id for s in here} >= {"ring"}
    ring = next(s for s in here if s.site_id == "ring")
    assert ring.n_epochs == 5  # both of its files, on one worker, in order
    there = load_sequences(files, settings=FAST, scheduler=cluster.scheduler_address)
    assert_same_sites(here, there)
    # the order of the caller's files, not the order the tasks finished in
    reverse = load_sequences(files[::-1], settings=FAST, scheduler=cluster.scheduler_address)
    assert [s.site_id for s in reverse] == [s.site_id for s in load_sequences(files[::-1])]


def test_a_relative_path_is_named_as_given(files, here, cluster, monkeypatch):
    directory = Path(files[0]).parent
    monkeypatch.chdir(directory.parent)
    given = [f"{directory.name}/{Path(f).name}" for f in files[:2]]
    there = load_sequences(given, settings=FAST, scheduler=cluster.scheduler_address)
    assert [s.source for s in there] == given
    assert [s.source for s in load_sequences(given, settings=FAST)] == given


def test_a_rejected_or_missing_file_is_named_as_on_this_machine(files, tmp_path, cluster):
    bad = [files[0], str(BROKEN / "missing_x.nc"), str(tmp_path / "nowhere.nc")]
    with pytest.raises(ValueError) as local:
        load_sequences(bad, settings=FAST)
    with pytest.raises(ValueError) as remote:
        load_sequences(bad, settings=FAST, scheduler=cluster.scheduler_address)
    assert str(remote.value) == str(local.value)
    assert "missing_x.nc: x" in str(remote.value) and "nowhere.nc" in str(remote.value)
    assert "gprwarn-score-" not in str(remote.value)  # no worker's scratch copy named


def test_a_killed_worker_s_site_is_scored_again_elsewhere(files, cluster):
    with killing_a_busy_worker(cluster.scheduler_address) as killed:
        there = load_sequences(files[:2], settings=SLOW, scheduler=cluster.scheduler_address)
    assert killed, "no worker was caught running a task"
    assert all(key.startswith("gprwarn-score-") for key in killed)
    assert dask.config.get("scheduler", None) is None  # no client left as dask's default
    assert_same_sites(load_sequences(files[:2], settings=SLOW), there)


def test_a_site_whose_task_loses_its_worker_too_often_is_named(files):
    with local_cluster(1, allowed_failures=0) as fragile:  # the first loss is one too many
        with killing_a_busy_worker(fragile.scheduler_address) as killed:
            with pytest.raises(TaskLost) as lost:
                load_sequences(files[:2], settings=SLOW, scheduler=fragile.scheduler_address)
    assert killed
    k = int(killed[0].split("-")[2])  # gprwarn-score-INDEX-RUN: the site the worker ran
    assert str(lost.value).startswith(f"{files[k]}: KilledWorker")


def test_a_lost_scheduler_stops_the_work_at_once(tmp_path):
    with scheduler_and_worker(tmp_path) as (address, scheduler):
        started = threading.Event()
        outcome: list[BaseException] = []

        def run() -> None:
            try:
                for _ in as_completed(
                    time.sleep, [0.5, 30, 30, 30], scheduler=address, jobs=1, name="test"
                ):
                    started.set()
            except BaseException as exc:
                outcome.append(exc)

        thread = threading.Thread(target=run)
        thread.start()
        wait_for(started.is_set, "the first task")
        scheduler.kill()
        killed_at = time.monotonic()
        thread.join(timeout=60)
        assert not thread.is_alive()
        assert time.monotonic() - killed_at < 20
    assert len(outcome) == 1 and isinstance(outcome[0], SchedulerLost), outcome
    assert str(outcome[0]) == f"lost the dask scheduler at {address}"


@pytest.mark.parametrize("command", ["evaluate", "train"])
def test_the_commands_score_on_a_cluster(files, cluster, tmp_path, command):
    args = [command, *files[:-2], "--scheduler", cluster.scheduler_address]
    if command == "train":
        args += ["-o", str(tmp_path / "m.json")]
    else:
        args += ["--json"]
    there = CliRunner().invoke(main, args)
    assert there.exit_code == 0, there.output
    args = [a for a in args if a not in ("--scheduler", cluster.scheduler_address)]
    if command == "train":
        args[args.index("-o") + 1] = str(tmp_path / "here.json")
    here = CliRunner().invoke(main, args)
    assert here.exit_code == 0, here.output
    if command == "train":
        model = json.loads((tmp_path / "m.json").read_text())
        reference = json.loads((tmp_path / "here.json").read_text())
        for doc in (model, reference):
            doc.pop("checksum", None)
        assert model == reference
    else:
        assert json.loads(there.output) == json.loads(here.output)


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)


def test_a_local_cluster_says_nothing_of_its_own_when_dask_s_port_is_taken(files):
    """dask serves HTTP on 8787 unless told otherwise, and warns on stderr when that port is
    another's (a dashboard, a second cluster): the command's output must not carry it."""
    holder = socket.socket()
    try:
        holder.bind(("127.0.0.1", 8787))
        holder.listen()
    except OSError:
        pass  # someone holds it already: the case to test
    try:
        result = _run(
            "from gprwarn.cli import main\n"
            f"main(['evaluate', {files[-3]!r}, '--scheduler', 'local', '--json'])"
        )
    finally:
        holder.close()
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    assert json.loads(result.stdout)["sequences"]


def test_a_scheduler_without_distributed_installed_says_what_to_install(files):
    result = _run(
        "import sys; sys.modules['distributed'] = None\n"  # import distributed -> ImportError
        "from gprwarn.cli import main\n"
        f"main(['evaluate', {files[0]!r}, '--scheduler', 'local'])"
    )
    assert result.returncode == 2, result.stdout + result.stderr
    assert result.stderr == (
        "gprwarn evaluate: --scheduler needs dask.distributed: "
        "pip install 'gprwarn[distributed]'\n"
    )


def test_an_unreachable_scheduler_is_one_line(files):
    result = _run(
        "import gprwarn.cluster; gprwarn.cluster.CONNECT_TIMEOUT = 1\n"  # not the 30 s default
        "from gprwarn.cli import main\n"
        f"main(['evaluate', {files[0]!r}, '--scheduler', 'tcp://127.0.0.1:9'])"
    )
    assert result.returncode == 1, result.stdout + result.stderr
    assert result.stderr.startswith("gprwarn evaluate: cannot reach the dask scheduler at tcp://")
    assert result.stderr.count("\n") == 1, result.stderr
