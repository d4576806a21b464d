"""Campaigns on a real dask cluster: same files as --jobs 1, resumable, a killed worker, a lost
scheduler, and the one line that says what to install when dask.distributed is missing.

The sequences are the cheapest real ones (coarse scene, one blast, two-epoch quiet sites:
about a second each), simulated for real: a dask worker is another process, where no
monkeypatched stand-in would reach.
"""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import sys
from pathlib import Path

import dask
import netCDF4
import numpy as np
import pytest
from dask_clusters import killing_a_busy_worker, local_cluster, scheduler_and_worker, wait_for

from gprwarn.survey import read_survey
from synth import campaign as cp

ROOT = Path(__file__).resolve().parent.parent


def tiny_plan(n: int = 3, seed: int = 5) -> list[cp.SequenceSpec]:
    return cp.plan(n, seed=seed, blasts=1, quiet_epochs=2, quiet_fraction=0.25)


def contents(path: Path) -> dict:
    """Every variable's raw array, dtype and attributes, and the global attributes."""
    with netCDF4.Dataset(path) as ds:
        ds.set_auto_maskandscale(False)
        out = {"": {k: ds.getncattr(k) for k in ds.ncattrs()}}
        for name, var in ds.variables.items():
            attrs = {k: var.getncattr(k) for k in var.ncattrs()}
            out[name] = (var.dimensions, var.dtype.str, np.asarray(var[:]), attrs)
    return out


def assert_same_campaign(a: Path, b: Path) -> None:
    names = sorted(p.name for p in a.glob("*.nc"))
    assert names == sorted(p.name for p in b.glob("*.nc"))
    assert names, "no survey file to compare"
    for name in names:
        left, right = contents(a / name), contents(b / name)
        assert left.keys() == right.keys(), name
        assert json.dumps(left[""], default=str) == json.dumps(right[""], default=str), name
        for var in left.keys() - {""}:
            dims, dtype, values, attrs = left[var]
            assert (dims, dtype) == right[var][:2], f"{name}: {var}"
            # bit for bit: the bytes of the arrays, NaNs included
            assert values.tobytes() == right[var][2].tobytes(), f"{name}: {var}"
            assert json.dumps(attrs, default=str) == json.dumps(right[var][3], default=str)


def no_temporary_files(directory: Path) -> bool:
    return not [p for p in directory.iterdir() if p.name.startswith(".")]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The tiny campaign simulated in this process, one sequence after another (--jobs 1)."""
    out = tmp_path_factory.mktemp("jobs1")
    assert cp.run_campaign(tiny_plan(), out, jobs=1) == {}
    return out


@pytest.fixture(scope="module")
def cluster():
    """A real two-process LocalCluster on 127.0.0.1, shared by the tests of this module."""
    with local_cluster(2) as c:
        yield c


def test_a_cluster_writes_the_same_files_as_one_process(tmp_path, reference, cluster):
    progress = []
    failed = cp.run_campaign(
        tiny_plan(),
        tmp_path,
        scheduler=cluster.scheduler_address,
        on_done=lambda *a: progress.append(a),
    )
    assert failed == {}
    assert sorted(p[0] for p in progress) == sorted(s.name for s in tiny_plan())
    assert sorted(p[3] for p in progress) == [1, 2, 3]
    assert_same_campaign(reference, tmp_path)
    assert no_temporary_files(tmp_path)


def test_a_cluster_rerun_computes_only_what_is_missing(tmp_path, reference, cluster):
    kept = ["seq0000.nc", "quiet0000.nc"]
    for name in kept:
        shutil.copy2(reference / name, tmp_path / name)
    inodes = {name: (tmp_path / name).stat().st_ino for name in kept}
    # A temporary file a killed writer left behind is not a written sequence.
    (tmp_path / ".seq0001.nc.abc123.tmp").write_bytes(b"half")
    progress = []
    failed = cp.run_campaign(
        tiny_plan(),
        tmp_path,
        scheduler=cluster.scheduler_address,
        on_done=lambda *a: progress.append(a),
    )
    assert failed == {}
    assert [p[0] for p in progress] == ["seq0001"]
    assert {name: (tmp_path / name).stat().st_ino for name in kept} == inodes
    (tmp_path / ".seq0001.nc.abc123.tmp").unlink()
    assert_same_campaign(reference, tmp_path)


def test_a_killed_worker_s_sequence_is_run_again_elsewhere(tmp_path, reference, cluster):
    progress = []
    with killing_a_busy_worker(cluster.scheduler_address) as killed:
        failed = cp.run_campaign(
            tiny_plan(),
            tmp_path,
            scheduler=cluster.scheduler_address,
            on_done=lambda *a: progress.append(a),
        )
    assert killed, "no worker was caught running a task"
    # No client left behind as dask's default scheduler (xarray would ask it to write netCDF).
    assert dask.config.get("scheduler", None) is None
    assert failed == {}
    # every sequence exactly once, the killed one included, and the same files as --jobs 1
    names = [p[0] for p in progress]
    assert sorted(names) == sorted(s.name for s in tiny_plan())
    # the killed task's key is synth-INDEX-RUN
    assert {tiny_plan()[int(key.split("-")[1])].name for key in killed} <= set(names)
    assert_same_campaign(reference, tmp_path)
    assert no_temporary_files(tmp_path)


def test_a_lost_scheduler_stops_the_campaign_in_one_line_and_a_rerun_resumes(tmp_path):
    out = tmp_path / "campaign"
    with scheduler_and_worker(tmp_path) as (address, scheduler):
        args = ["--sequences", "4", "--seed", "5", "--blasts", "1", "--quiet-epochs", "2"]
        args += ["--out", str(out)]
        run = subprocess.Popen(
            [sys.executable, "-m", "synth", "campaign", *args, "--scheduler", address],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        wait_for(lambda: any(out.glob("*.nc")), "the first survey file")
        scheduler.kill()
        stdout, stderr = run.communicate(timeout=60)
    assert run.returncode == 1, stdout + stderr
    assert "Traceback" not in stderr
    errors = [line for line in stderr.splitlines() if line.startswith("Error")]
    assert len(errors) == 1 and "lost the dask scheduler" in errors[0], stderr
    written = sorted(out.glob("*.nc"))
    assert 1 <= len(written) < 4
    for path in written:  # each file whole
        assert read_survey(path).n_epochs == 2
    assert no_temporary_files(out)
    inodes = {p.name: p.stat().st_ino for p in written}

    rerun = subprocess.run(
        [sys.executable, "-m", "synth", "campaign", *args],  # any way of running resumes
        capture_output=True,
        text=True,
        timeout=300,  # three sequences simulated here, one after another
    )
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr
    assert f"{len(written)} of 4 sequences already in" in rerun.stdout
    assert len(list(out.glob("*.nc"))) == 4
    assert {p: (out / p).stat().st_ino for p in inodes} == inodes


def test_a_scheduler_without_distributed_installed_says_what_to_install(tmp_path):
    out = tmp_path / "c"
    code = (
        "import sys; sys.modules['distributed'] = None\n"  # import distributed -> ImportError
        "from synth.cli import main\n"
        f"main(['campaign', '--sequences', '2', '--out', {str(out)!r}, '--scheduler', 'local'])"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 2, result.stdout + result.stderr
    assert result.stderr == (
        "Error: --scheduler needs dask.distributed: pip install 'gprwarn[distributed]'\n"
    )
    assert not out.exists()  # nothing written before the check


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_is_a_bar_on_a_terminal_and_plain_lines_in_a_log(monkeypatch):
    log = io.StringIO()
    monkeypatch.setattr(sys, "stderr", log)
    cp.progress_line("seq0000", None, 3.2, 1, 2)
    cp.progress_line("seq0001", "RuntimeError: x", 0.1, 2, 2)
    assert log.getvalue() == "1/2 seq0000: 3 s\n2/2 seq0001: FAILED RuntimeError: x\n"

    term = _Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    for k in range(1, 4):
        cp.progress_line(f"seq000{k}", None, 1.0, k, 3)
    text = term.getvalue()
    assert text.count("\n") == 1 and text.endswith("\n")  # redrawn in place, closed at the end
    assert text.count("\r") == 3
    assert text.rstrip().endswith("[" + "#" * 30 + "] 3/3 seq0003: 1 s")


@pytest.mark.parametrize("script", ["build_default_model.py", "evaluate.py"])
def test_the_scripts_pass_the_scheduler_on(tmp_path, script):
    """The scripts' campaign step takes --scheduler too, and says what to install without it."""
    out = tmp_path / "c"
    code = (
        "import runpy, sys; sys.modules['distributed'] = None\n"
        f"sys.argv = [{script!r}, '--campaign', {str(out)!r}, '--scheduler', 'local']\n"
        f"runpy.run_path({str(ROOT / 'scripts' / script)!r}, run_name='__main__')"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 2, result.stdout + result.stderr
    assert result.stderr == (
        "Error: --scheduler needs dask.distributed: pip install 'gprwarn[distributed]'\n"
    )
    assert not out.exists()


def test_an_unreachable_scheduler_is_one_line(tmp_path):
    out = tmp_path / "c"
    code = (
        "import gprwarn.cluster; gprwarn.cluster.CONNECT_TIMEOUT = 1\n"  # not the 30 s default
        "from synth.cli import main\n"
        f"main(['campaign', '--sequences', '2', '--out', {str(out)!r}, "
        "'--scheduler', 'tcp://127.0.0.1:9'])"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 1, result.stdout + result.stderr
    assert result.stderr.startswith("Error: cannot reach the dask scheduler at tcp://127.0.0.1:9")
    assert result.stderr.count("\n") == 1, result.stderr
    assert not list(out.glob("*.nc"))
