"""``python -m synth blast``: arguments, output file, errors."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from gprwarn.survey import read_survey
from synth.cli import main
from synth.integrator import SimulationError
from synth.stages import RunConfig


def test_quiet_site_writes_noise_only_epochs(tmp_path):
    out = tmp_path / "quiet.nc"
    result = CliRunner().invoke(
        main,
        [
            "blast",
            "--preset",
            "coarse",
            "--blasts",
            "0",
            "--epochs",
            "3",
            "--seed",
            "4",
            "--noise",
            "0.05",
            "--site-id",
            "quiet",
            "--out",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    assert "epoch  2 (blast 0): crown displacement" in result.output
    s = read_survey(out)
    assert s.site_id == "quiet" and s.n_epochs == 3 and (s.events == 0).all()
    assert s.position_sigma == 0.05
    # Same rock every epoch: the epochs differ by noise only (sqrt(2) sigma per coordinate).
    diff = s.positions[1] - s.positions[0]
    assert np.nanstd(diff) == pytest.approx(0.05 * np.sqrt(2), rel=0.15)
    assert (s.truth["truth_crown_displacement"] == s.truth["truth_crown_displacement"][0]).all()


def test_bad_arguments_exit_non_zero_and_write_nothing(tmp_path):
    out = tmp_path / "x.nc"
    runner = CliRunner()
    bad = [
        ["blast", "--preset", "fine", "--out", str(out)],
        ["blast", "--blasts", "2", "--epochs", "3", "--out", str(out)],
        ["blast", "--noise", "-1", "--out", str(out)],
        ["blast", "--missing", "1.0", "--out", str(out)],
        ["blast", "--blasts", "-1", "--out", str(out)],
        ["blast", "--physics", "elastic", "--out", str(out)],
    ]
    for args in bad:
        result = runner.invoke(main, args)
        assert result.exit_code == 2, (args, result.output)
    assert not out.exists()


def test_module_entry_point_help():
    result = subprocess.run(
        [sys.executable, "-m", "synth", "blast", "--help"], capture_output=True, text=True
    )
    assert result.returncode == 0
    for option in (
        "--preset",
        "--blasts",
        "--epochs",
        "--seed",
        "--peak-pressure",
        "--noise",
        "--site-id",
        "--out",
        "--calibration",
    ):
        assert option in result.stdout


def test_unstable_run_exits_non_zero_and_writes_nothing(tmp_path, monkeypatch):
    import synth.run
    from synth.integrator import SimulationError

    def unstable(*args, **kwargs):
        raise SimulationError("simulation unstable during blast 3 at step 812 (dt = 2e-4 s)")

    monkeypatch.setattr(synth.run, "simulate", unstable)
    out = tmp_path / "x.nc"
    result = CliRunner().invoke(main, ["blast", "--preset", "coarse", "--out", str(out)])
    assert result.exit_code == 1
    assert "step 812" in result.output and "nothing written" in result.output
    assert not out.exists()


@pytest.mark.parametrize("tty", [True, False])
def test_progress_bar_only_on_a_terminal(tmp_path, monkeypatch, tty):
    import synth.cli
    import synth.run
    from synth.integrator import SimulationError

    seen = {}

    def record(*args, progress=None, **kwargs):
        seen["progress"] = progress
        if progress is not None:
            progress(1, 0.5)
        raise SimulationError("stop here")

    monkeypatch.setattr(synth.run, "simulate", record)
    monkeypatch.setattr(synth.cli, "_on_terminal", lambda: tty)
    result = CliRunner().invoke(
        main, ["blast", "--preset", "coarse", "--out", str(tmp_path / "x")]
    )
    assert result.exit_code == 1
    assert (seen["progress"] is not None) == tty
    assert ("\r" in result.stderr) == tty


def test_the_physics_sets_its_calibration_and_lattice_and_options_override_them(
    tmp_path, monkeypatch
):
    import synth.run
    from synth.stages import PHYSICS

    seen = []

    def record(scene, config, **kwargs):
        seen.append((scene, config))
        raise SimulationError("stop here")

    monkeypatch.setattr(synth.run, "simulate", record)
    args = ["blast", "--preset", "coarse", "--blasts", "1", "--out", str(tmp_path / "x.nc")]
    CliRunner().invoke(main, args)
    overrides = ["--lattice", "columns", "--calibration", "0.007", "--damage-rate", "0.2"]
    CliRunner().invoke(main, [*args, "--physics", "rigid", *overrides])
    (pb_scene, pb_config), (rigid_scene, rigid_config) = seen
    default = PHYSICS["parallel-bond"]
    assert pb_scene.lattice == "columns" and pb_scene.bond_radius == 1.0
    assert pb_config.pulse.calibration == default.calibration == 0.0055
    assert (pb_config.damage_threshold, pb_config.damage_rate) == (0.3, 0.15)
    assert rigid_scene.lattice == "columns" and rigid_scene.bond_radius == 0.0
    assert rigid_config.pulse.calibration == 0.007 and rigid_config.damage_rate == 0.2
    assert rigid_config.damage_threshold == RunConfig().damage_threshold
    assert not (tmp_path / "x.nc").exists()


def test_physics_option_reaches_the_scene_and_the_file(tmp_path, monkeypatch):
    import synth.run

    seen = {}
    real = synth.run.simulate

    def record(scene, config, **kwargs):
        seen["scene"], seen["config"] = scene, config
        return real(scene, config, **kwargs)

    monkeypatch.setattr(synth.run, "simulate", record)
    out = tmp_path / "pb.nc"
    args = ["blast", "--preset", "coarse", "--blasts", "0", "--physics", "parallel-bond"]
    result = CliRunner().invoke(main, [*args, "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert seen["scene"].bond_radius == 1.0 and seen["scene"].rolling_friction > 0
    assert seen["config"].undamped_flight and seen["config"].spin_damping == 0.0
    attrs = read_survey(out).attrs
    assert attrs["synth_bond_radius"] == 1.0
    assert attrs["synth_rolling_friction"] == seen["scene"].rolling_friction
    assert attrs["synth_lattice"] == "columns" and attrs["synth_damage_rate"] == 0.15
    assert attrs["synth_physics"] == "parallel-bond"
    assert "settled in" in result.output


@pytest.mark.parametrize("where", ["through_a_file", "proc"])
def test_an_unwritable_out_is_refused_in_one_line_before_simulating(tmp_path, monkeypatch, where):
    import synth.run

    calls = []
    monkeypatch.setattr(synth.run, "simulate", lambda *a, **k: calls.append(1))
    (tmp_path / "afile").write_text("")
    out = tmp_path / "afile" / "x.nc" if where == "through_a_file" else Path("/proc/x.nc")
    result = CliRunner().invoke(main, ["blast", "--blasts", "1", "--out", str(out)])
    assert result.exit_code == 2, result.output
    assert result.output.startswith("Error: --out ") and result.output.count("\n") == 1
    assert calls == []
    campaign = ["campaign", "--sequences", "1", "--out", str(out.parent / "camp")]
    done = subprocess.run(
        [sys.executable, "-m", "synth", *campaign], capture_output=True, text=True
    )
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.startswith("Error: ") and done.stderr.count("\n") == 1


def test_disks_too_fine_or_too_coarse_for_the_scene_are_refused(tmp_path):
    out = tmp_path / "x.nc"
    args = ["blast", "--preset", "coarse", "--blasts", "0", "--epochs", "1", "--out", str(out)]
    fine = CliRunner().invoke(main, [*args, "--particle-radius", "0.01"])
    assert fine.exit_code == 2 and "would pack about 3.09e+07 disks" in fine.output
    coarse = CliRunner().invoke(main, [*args, "--particle-radius", "8"])
    assert coarse.exit_code == 1 and "too coarse for this scene" in coarse.output
    assert "Traceback" not in coarse.output and not out.exists()
    noise = CliRunner().invoke(main, [*args, "--noise", "0"])
    assert noise.exit_code == 2 and "--noise" in noise.output
