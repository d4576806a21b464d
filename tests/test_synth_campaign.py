"""Campaign plans (ranges, held-out bins, determinism), resumable runs, failures, the command."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from synth import campaign as cp
from synth.blast import STUDY_PEAK_PRESSURE
from synth.scene import preset
from synth.stages import PHYSICS, RunConfig


def _bin(name, value):
    low, high, log = cp.RANGES[name]
    if log:
        u = (math.log(value) - math.log(low)) / (math.log(high) - math.log(low))
    else:
        u = (value - low) / (high - low)
    return min(int(u * cp.BINS), cp.BINS - 1)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**31), st.integers(0, 2**31))
def test_train_and_test_values_never_share_a_bin(seed_a, seed_b):
    train = cp.plan(12, seed=seed_a, split="train")
    test = cp.plan(12, seed=seed_b, split="test")
    for name, (low, high, _) in cp.RANGES.items():
        for spec in train:
            v = getattr(spec, name)
            assert low <= v <= high
            assert _bin(name, v) % 2 == 0
        for spec in test:
            assert _bin(name, getattr(spec, name)) % 2 == 1


def test_plan_is_deterministic_and_per_sequence():
    a = cp.plan(8, seed=3, quiet_fraction=0.0)
    assert a == cp.plan(8, seed=3, quiet_fraction=0.0)
    assert a[:5] == cp.plan(5, seed=3, quiet_fraction=0.0)  # a spec depends on its index only
    assert cp.plan(8, seed=4, quiet_fraction=0.0) != a
    assert len({s.seed for s in a}) == 8


def test_quiet_sequences():
    specs = cp.plan(8, seed=1, blasts=5, quiet_fraction=0.25, quiet_epochs=30)
    quiet = [s for s in specs if s.quiet]
    assert [s.name for s in quiet] == ["quiet0000", "quiet0001"]
    assert all(s.blasts == 0 and s.epochs == 30 for s in quiet)
    assert all(s.blasts == 5 and s.epochs == 6 for s in specs if not s.quiet)
    assert specs[0].attrs()["campaign_quiet"] == 0


def test_bad_plans():
    with pytest.raises(ValueError, match="split"):
        cp.plan(2, seed=0, split="validation")
    with pytest.raises(ValueError, match="quiet_fraction"):
        cp.plan(2, seed=0, quiet_fraction=1.5)
    with pytest.raises(ValueError, match="preset"):
        cp.plan(2, seed=0, preset="fine")
    with pytest.raises(ValueError, match="physics"):
        cp.plan(2, seed=0, physics="elastic")


@pytest.mark.parametrize("split", cp.SPLITS)
def test_the_default_preset_draws_its_radius_and_k0_and_shares_the_rest(split):
    ranges = cp.PRESET_RANGES["default"]
    coarse = cp.plan(24, seed=5, split=split)
    fine = cp.plan(24, seed=5, split=split, preset="default", physics="parallel-bond")
    parity = cp.SPLITS.index(split)
    for spec in fine:
        for name in ("particle_radius", "k0"):
            low, high, _ = ranges[name]
            value = getattr(spec, name)
            assert low <= value <= high
            assert min(int((value - low) / (high - low) * cp.BINS), cp.BINS - 1) % 2 == parity
    assert len({round(s.k0, 1) for s in fine}) >= 3  # several K0 values, not one
    assert {s.preset for s in fine} == {"default"}
    assert {s.physics for s in fine} == {"parallel-bond"}
    # The same site at two resolutions: everything but the disks and K0 is shared,
    # and the coarse plan keeps the scene's K0 (its sequences are what they were).
    shared = [f.name for f in dataclasses.fields(cp.SequenceSpec)]
    shared = [n for n in shared if n not in ("particle_radius", "k0", "preset", "physics")]
    for a, b in zip(coarse, fine, strict=True):
        assert [getattr(a, n) for n in shared] == [getattr(b, n) for n in shared]
        assert a.k0 == preset("coarse").lateral_stress_ratio and a.physics == b.physics


def test_site_ids_are_unique_across_presets_and_physics():
    plans = [
        cp.plan(6, seed=3, quiet_fraction=0.5, preset=p, physics=f)
        for p in cp.PRESET_RANGES
        for f in PHYSICS
    ]
    ids = [s.site_id for specs in plans for s in specs]
    assert len(set(ids)) == len(ids)
    # The coarse rigid campaigns keep the ids their files already carry.
    spec = cp.plan(1, seed=3, physics="rigid")[0]
    assert spec.site_id == f"campaign-train-seq0000-{spec.seed}"
    spec = cp.plan(1, seed=3)[0]
    assert spec.site_id == f"campaign-parallel-bond-train-seq0000-{spec.seed}"


def test_a_spec_is_simulated_with_its_preset_k0_and_physics():
    spec = cp.plan(1, seed=2, preset="default", physics="parallel-bond")[0]
    scene, config = cp.scene_and_config(spec)
    assert scene.particle_radius == spec.particle_radius
    assert scene.lateral_stress_ratio == spec.k0
    assert scene.cover == spec.cover
    assert [j.dip_deg for j in scene.joint_sets] == [spec.dip_1, spec.dip_2]
    physics = PHYSICS["parallel-bond"]
    assert all(getattr(scene, k) == v for k, v in physics.scene.items())
    assert all(getattr(config, k) == v for k, v in physics.run.items())
    assert config.pulse.calibration == physics.calibration
    assert config.pulse.applied_peak == pytest.approx(
        STUDY_PEAK_PRESSURE * spec.peak_factor * physics.calibration
    )
    rigid = cp.plan(1, seed=2, physics="rigid")[0]
    scene, config = cp.scene_and_config(rigid)
    assert scene == preset("coarse").with_(
        particle_radius=rigid.particle_radius,
        cover=rigid.cover,
        joint_sets=scene.joint_sets,
    )
    assert config.spin_damping == RunConfig().spin_damping


@pytest.fixture
def fake_simulator(monkeypatch):
    """Replace the simulation (minutes) by a tiny survey of the same name; count the calls."""
    from monitor_sites import site_survey

    from gprwarn.survey import write_survey

    calls = []

    def run(spec, out_dir):
        calls.append(spec.name)
        if spec.name == "seq0001" and monkeypatch_fail["on"]:
            raise RuntimeError("blew up")
        survey = site_survey(site_id=spec.name, convergence=[0.0] * spec.epochs, seed=spec.seed)
        return str(write_survey(survey, f"{out_dir}/{spec.name}.nc"))

    monkeypatch_fail = {"on": False}
    monkeypatch.setattr(cp, "run_sequence", run)
    return calls, monkeypatch_fail


def test_rerun_skips_what_is_written(tmp_path, fake_simulator):
    calls, _fail = fake_simulator
    specs = cp.plan(4, seed=0, blasts=2)
    progress = []
    assert cp.run_campaign(specs, tmp_path, on_done=lambda *a: progress.append(a)) == {}
    assert sorted(calls) == sorted(s.name for s in specs)
    assert [p[3:] for p in progress] == [(1, 4), (2, 4), (3, 4), (4, 4)]
    (tmp_path / "seq0000.nc").unlink()
    calls.clear()
    cp.run_campaign(specs, tmp_path)
    assert calls == ["seq0000"]
    assert (tmp_path / "campaign.json").exists()


def test_a_failed_sequence_does_not_stop_the_others(tmp_path, fake_simulator):
    _calls, fail = fake_simulator
    fail["on"] = True
    failed = cp.run_campaign(cp.plan(3, seed=0, quiet_fraction=0.0), tmp_path)
    assert failed == {"seq0001": "RuntimeError: blew up"}
    assert sorted(p.name for p in tmp_path.glob("*.nc")) == ["seq0000.nc", "seq0002.nc"]
    assert not list(tmp_path.glob(".*tmp"))


def test_command(tmp_path, fake_simulator):
    _calls, fail = fake_simulator
    out = tmp_path / "c"
    args = ["--sequences", "4", "--seed", "1", "--blasts", "2", "--out", str(out)]
    result = CliRunner().invoke(cp.campaign, args)
    assert result.exit_code == 0, result.output
    assert "4 of 4 sequences" in result.output
    result = CliRunner().invoke(cp.campaign, args)
    assert "4 of 4 sequences already in" in result.output
    fail["on"] = True
    (out / "seq0001.nc").unlink()
    result = CliRunner().invoke(cp.campaign, args)
    assert result.exit_code == 1
    assert "FAILED seq0001: RuntimeError: blew up" in result.output


def test_a_directory_holds_one_plan(tmp_path, fake_simulator):
    calls, _fail = fake_simulator
    # Rigid: the physics of the manifests written before presets and physics existed.
    specs = cp.plan(3, seed=0, blasts=2, quiet_fraction=0.0, physics="rigid")
    cp.run_campaign(specs, tmp_path)
    manifest = (tmp_path / "campaign.json").read_bytes()
    calls.clear()
    other = cp.plan(3, seed=0, blasts=2, quiet_fraction=0.0, preset="default", physics="rigid")
    planned = r"campaign.json: seq0000 was planned with .*preset = 'coarse' \(this run: 'def"
    with pytest.raises(cp.CampaignMismatch, match=planned):
        cp.run_campaign(other, tmp_path)
    (tmp_path / "seq0002.nc").unlink()
    with pytest.raises(cp.CampaignMismatch, match="seed"):
        cp.run_campaign(cp.plan(3, seed=1, blasts=2, quiet_fraction=0.0), tmp_path)
    assert calls == [] and (tmp_path / "campaign.json").read_bytes() == manifest
    # A manifest from before presets existed holds their defaults: it resumes.
    old = json.loads(manifest)
    for entry in old["sequences"]:
        for key in ("preset", "k0", "physics"):
            del entry[key]
    (tmp_path / "campaign.json").write_text(json.dumps(old))
    assert cp.run_campaign(specs, tmp_path) == {}
    assert calls == ["seq0002"]
    args = ["--sequences", "3", "--blasts", "2", "--quiet-fraction", "0", "--out", str(tmp_path)]
    result = CliRunner().invoke(cp.campaign, [*args, "--preset", "default"])
    assert result.exit_code == 2
    assert result.output.startswith("Error: ") and result.output.count("\n") == 1
    assert "preset = 'coarse' (this run: 'default')" in result.output


@pytest.mark.slow
def test_a_real_quiet_site(tmp_path):
    from gprwarn.survey import read_survey

    spec = next(s for s in cp.plan(4, seed=9, blasts=1, quiet_epochs=3) if s.quiet)
    path = cp.run_sequence(spec, tmp_path)
    survey = read_survey(path)
    assert survey.n_epochs == 3
    assert survey.attrs["campaign_noise"] == pytest.approx(spec.noise)
    assert np.ptp(survey.truth["truth_crown_displacement"]) == 0.0


def test_a_sigtermed_campaign_takes_its_workers_with_it(tmp_path):
    # A campaign on a process pool, stopped by SIGTERM (cron's timeout, systemd) while
    # its workers simulate: it exits 143 with one line, and no worker outlives it.
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "c"
    args = ["--sequences", "4", "--blasts", "8", "--quiet-fraction", "0", "--jobs", "2"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "synth", "campaign", *args, "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group: the test can see who is left
    )
    group = proc.pid

    def members() -> list[int]:
        pids = []
        for entry in os.listdir("/proc"):
            if entry.isdigit():
                try:
                    if os.getpgid(int(entry)) == group and int(entry) != proc.pid:
                        pids.append(int(entry))
                except ProcessLookupError:
                    pass
        return pids

    deadline = time.monotonic() + 60
    while len(members()) < 2 and time.monotonic() < deadline:  # the workers are up
        time.sleep(0.2)
    assert len(members()) >= 2, "the campaign never started its workers"
    time.sleep(2.0)  # and busy
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "stopped by SIGTERM" in err and "Traceback" not in err
    deadline = time.monotonic() + 15
    while members() and time.monotonic() < deadline:
        time.sleep(0.2)
    left = members()
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert not left, f"processes outlived the campaign: {left}"
    # What was written is whole: every file there reads.
    from gprwarn.survey import read_survey

    for path in out.glob("*.nc"):
        read_survey(path)


def test_a_directory_that_cannot_be_made_is_refused_before_simulating(tmp_path, fake_simulator):
    calls, _fail = fake_simulator
    (tmp_path / "afile").write_text("")
    with pytest.raises(cp.CampaignUnwritable, match="cannot write the campaign there"):
        cp.run_campaign(cp.plan(2, seed=0, blasts=1), tmp_path / "afile" / "camp")
    assert calls == []
