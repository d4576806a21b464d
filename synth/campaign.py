"""Campaigns: many blast sequences (and quiet sites) with varied rock, load and survey.

A campaign is a directory of survey files, one per sequence, named
``seq0000.nc`` (blast sequences) and ``quiet0000.nc`` (quiet sites: the settled
rock surveyed again and again, noise only). Each sequence's parameters are
drawn from the campaign seed and the sequence's index alone, so a sequence is
the same whatever else the campaign holds, and a rerun skips files already
written (the survey writer replaces a file atomically, so a file that exists is
complete).

Parameter ranges (:data:`RANGES`) and why:

=================  ===================  ==================================================
parameter          range                why
=================  ===================  ==================================================
peak_factor        0.4 - 1.3 x study    from sites that barely crack to fast collapse
joint_spacing      4.0 - 6.0 m          the study's 5 m mosaic, +-20 %
dip_1              40 - 60 deg          the study's 50 deg set, +-10 deg
dip_2              90 - 110 deg         the study's 100 deg set, +-10 deg
cover              12 - 20 m            the study's 16 m crown depth, +-25 %
particle_radius    0.60 - 1.45 m        from the study's resolution (0.625 m), where roofs
                                        sag block by block over several blasts, to the
                                        coarse preset's (1.25 m), where two or three disks
                                        make a block's thickness and roofs fall in metres
                                        at once: both failure modes in one campaign
noise              0.005 - 0.05 m       GPR centroid uncertainty, log-uniform
missing            0 - 0.08             fraction of blocks the survey fails to detect
=================  ===================  ==================================================

A campaign of the ``default`` preset (:data:`PRESET_RANGES`, ``--preset default``)
draws the same parameters but for two: ``particle_radius`` 0.55 - 0.70 m, around
the study's resolution (0.625 m), where a block holds four times the disks it
holds at the coarse preset; and ``k0`` 1.0 - 2.0, the default 1.5 +- 0.5, which
decides whether the roof is clamped or lets its wedges go. The coarse preset keeps
K0 at the scene's 1.5 and draws nothing more.

Held-out parameter values: every range is cut into :data:`BINS` equal bins; a
``train`` campaign draws each parameter from the even bins, a ``test`` campaign
from the odd ones, so no evaluated sequence shares a parameter value with a
training one (and ``test`` campaigns should use another ``--seed`` too).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click
import numpy as np

from synth.options import physics_option, preset_option
from synth.scene import DEFAULT_K0
from synth.stages import DEFAULT_PHYSICS, PHYSICS

if TYPE_CHECKING:
    from gprwarn.survey import Survey
    from synth.scene import Scene
    from synth.stages import RunConfig

#: parameter -> (low, high, log-uniform?)
RANGES: dict[str, tuple[float, float, bool]] = {
    "peak_factor": (0.4, 1.3, False),
    "joint_spacing": (4.0, 6.0, False),
    "dip_1": (40.0, 60.0, False),
    "dip_2": (90.0, 110.0, False),
    "cover": (12.0, 20.0, False),
    "particle_radius": (0.6, 1.45, False),
    "noise": (0.005, 0.05, True),
    "missing": (0.0, 0.08, False),
}

#: Ranges by the campaign's scene preset (:func:`synth.scene.preset`); ``k0`` is
#: drawn after the sequence's seed, so a preset without it draws the same values
#: and seeds as before it existed.
PRESET_RANGES: dict[str, dict[str, tuple[float, float, bool]]] = {
    "coarse": RANGES,
    "default": {**RANGES, "particle_radius": (0.55, 0.70, False), "k0": (1.0, 2.0, False)},
}

#: Bins each range is cut into for the train/test split of parameter values.
BINS = 6

SPLITS = ("train", "test")

_SPLIT_SALT = {"train": 0, "test": 1}


@dataclass(frozen=True)
class SequenceSpec:
    """Everything that defines one sequence of a campaign."""

    name: str
    index: int
    quiet: bool
    seed: int
    blasts: int
    epochs: int
    split: str
    peak_factor: float
    joint_spacing: float
    dip_1: float
    dip_2: float
    cover: float
    particle_radius: float
    noise: float
    missing: float
    preset: str = "coarse"
    k0: float = DEFAULT_K0
    physics: str = "rigid"

    @property
    def site_id(self) -> str:
        """The survey's site id: unique across the campaigns one seed plans.

        The same plan at another preset or physics draws the same sequence
        seeds, so those are in the id (but for the coarse rigid campaigns, whose
        ids predate them): a store holding both campaigns keeps them apart.
        """
        usual = {"preset": "coarse", "physics": "rigid"}
        kinds = [getattr(self, key) for key in usual if getattr(self, key) != usual[key]]
        return "-".join(["campaign", *kinds, self.split, self.name, str(self.seed)])

    def attrs(self) -> dict[str, Any]:
        """Global attributes recording the spec in the survey file."""
        out: dict[str, Any] = {}
        for key, value in dataclasses.asdict(self).items():
            out[f"campaign_{key}"] = int(value) if isinstance(value, bool) else value
        return out


def _draw(
    rng: np.random.Generator,
    name: str,
    split: str,
    ranges: dict[str, tuple[float, float, bool]] = RANGES,
) -> float:
    low, high, log = ranges[name]
    if high == low:
        return low
    start = _SPLIT_SALT[split]
    # Even bins for train, odd for test: the split's values never meet.
    b = start + 2 * int(rng.integers(0, (BINS - start + 1) // 2))
    u = (b + rng.uniform()) / BINS
    if log:
        return float(math.exp(math.log(low) + u * (math.log(high) - math.log(low))))
    return float(low + u * (high - low))


def plan(
    sequences: int,
    *,
    seed: int,
    blasts: int = 12,
    quiet_fraction: float = 0.25,
    quiet_epochs: int | None = None,
    split: str = "train",
    preset: str = "coarse",
    physics: str = DEFAULT_PHYSICS,
) -> list[SequenceSpec]:
    """The specs of a campaign's sequences, deterministic in ``seed`` and ``split``.

    Parameters
    ----------
    sequences
        Total number of sequences (blast and quiet).
    blasts
        Blasts per blast sequence (epochs = blasts + 1).
    quiet_fraction
        Share of the sequences that are quiet sites; their index comes after
        the blast sequences'.
    quiet_epochs
        Epochs of a quiet site; default ``blasts + 1``.
    split
        ``"train"`` or ``"test"``: which bins of every range to draw from.
    preset
        The scene preset, ``"coarse"`` or ``"default"``; it picks the ranges
        (:data:`PRESET_RANGES`).
    physics
        ``"rigid"`` or ``"parallel-bond"`` (:data:`synth.stages.PHYSICS`).
    """
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    if preset not in PRESET_RANGES:
        raise ValueError(f"preset must be one of {sorted(PRESET_RANGES)}, got {preset!r}")
    if physics not in PHYSICS:
        raise ValueError(f"physics must be one of {sorted(PHYSICS)}, got {physics!r}")
    ranges = PRESET_RANGES[preset]
    drawn = [name for name in ranges if name != "k0"]
    if sequences < 0 or blasts < 0:
        raise ValueError("sequences and blasts must be >= 0")
    if not 0.0 <= quiet_fraction <= 1.0:
        raise ValueError(f"quiet_fraction must be in [0, 1], got {quiet_fraction}")
    n_quiet = round(quiet_fraction * sequences)
    n_blast = sequences - n_quiet
    specs = []
    for i in range(sequences):
        quiet = i >= n_blast
        # One stream per (campaign seed, split, sequence): a spec never depends on the others.
        rng = np.random.default_rng([seed, _SPLIT_SALT[split], i])
        values = {name: _draw(rng, name, split, ranges) for name in drawn}
        sequence_seed = int(rng.integers(0, 2**31 - 1))
        if "k0" in ranges:
            values["k0"] = _draw(rng, "k0", split, ranges)
        k = i - n_blast if quiet else i
        specs.append(
            SequenceSpec(
                name=f"{'quiet' if quiet else 'seq'}{k:04d}",
                index=i,
                quiet=quiet,
                seed=sequence_seed,
                blasts=0 if quiet else blasts,
                epochs=(quiet_epochs or blasts + 1) if quiet else blasts + 1,
                split=split,
                preset=preset,
                physics=physics,
                **values,
            )
        )
    return specs


def scene_and_config(spec: SequenceSpec) -> tuple[Scene, RunConfig]:
    """The scene and run configuration one sequence is simulated with."""
    from synth.blast import STUDY_PEAK_PRESSURE, Pulse
    from synth.scene import JointSet, preset
    from synth.stages import RunConfig, with_physics

    scene = preset(spec.preset).with_(
        particle_radius=spec.particle_radius,
        cover=spec.cover,
        joint_sets=(
            JointSet(spec.dip_1, spacing=spec.joint_spacing),
            JointSet(spec.dip_2, spacing=spec.joint_spacing),
        ),
        k0=spec.k0,
    )
    config = RunConfig(
        blasts=spec.blasts,
        # The physics sets its own calibration (synth.stages.PHYSICS).
        pulse=Pulse(peak=STUDY_PEAK_PRESSURE * spec.peak_factor),
        seed=spec.seed,
    )
    return with_physics(spec.physics, scene, config)


def simulate_sequence(spec: SequenceSpec) -> Survey:
    """Simulate one sequence; its survey carries the spec in its attributes.

    Deterministic in ``spec`` alone: whichever process or host runs it, the
    arrays are the same bit for bit.
    """
    from synth.run import simulate

    scene, config = scene_and_config(spec)
    survey = simulate(
        scene,
        config,
        epochs=spec.epochs if spec.quiet else None,
        site_id=spec.site_id,
        noise=spec.noise,
        missing_fraction=spec.missing,
    )
    survey.attrs.update(spec.attrs())
    return survey


def run_sequence(spec: SequenceSpec, out_dir: str | os.PathLike[str]) -> str:
    """Simulate one sequence and write ``out_dir/<name>.nc``; returns the path."""
    from synth.output import write

    path = Path(out_dir) / f"{spec.name}.nc"
    write(simulate_sequence(spec), path)
    return str(path)


def _run_one(spec: SequenceSpec, out_dir: str) -> tuple[str, str | None, float]:
    start = time.perf_counter()
    try:
        run_sequence(spec, out_dir)
    except Exception as exc:  # one failed sequence must not stop a campaign
        return spec.name, f"{type(exc).__name__}: {exc}", time.perf_counter() - start
    return spec.name, None, time.perf_counter() - start


def run_campaign(
    specs: list[SequenceSpec],
    out_dir: str | os.PathLike[str],
    *,
    jobs: int = 1,
    scheduler: str | None = None,
    on_done: Callable[[str, str | None, float, int, int], None] | None = None,
) -> dict[str, str]:
    """Run the sequences not yet written to ``out_dir``, over ``jobs`` processes.

    Writes ``out_dir/campaign.json`` with every spec first. Returns the failed
    sequences (name -> error); the others are written.

    Parameters
    ----------
    jobs
        Worker processes (a process pool on this machine; with ``scheduler``
        ``"local"``, the LocalCluster's workers).
    scheduler
        Run on dask.distributed (:mod:`synth.cluster`): a scheduler's address
        (``tcp://host:8786``) or ``"local"``. None: this machine only.
    on_done
        ``on_done(name, error, seconds, done, total)``, called as each completes.

    Raises
    ------
    CampaignMismatch
        ``out_dir`` holds a campaign planned otherwise; nothing is written.
    CampaignUnwritable
        ``out_dir`` or its manifest cannot be written; nothing is simulated.
    gprwarn.exceptions.DistributedMissing
        A scheduler was asked for without dask.distributed installed.
    gprwarn.exceptions.SchedulerLost
        The scheduler is unreachable or went away; what was written is whole.
    """
    if scheduler is not None:
        from gprwarn.cluster import require_distributed

        require_distributed()  # before anything is written
    out = Path(out_dir)
    check_plan(specs, out)
    ranges = PRESET_RANGES[specs[0].preset] if specs else RANGES
    manifest = {"format": "synth.campaign", "ranges": ranges, "bins": BINS}
    manifest["sequences"] = [dataclasses.asdict(s) for s in specs]
    tmp = out / ".campaign.json.tmp"
    try:
        out.mkdir(parents=True, exist_ok=True)
        tmp.write_text(json.dumps(manifest, indent=1))
        os.replace(tmp, out / "campaign.json")
    except OSError as exc:
        raise CampaignUnwritable(f"{out}: cannot write the campaign there ({exc})") from None
    todo = [s for s in specs if not (out / f"{s.name}.nc").exists()]
    failed: dict[str, str] = {}
    total = len(todo)
    if not todo:
        return failed

    def done(result: tuple[str, str | None, float], count: int) -> None:
        name, error, seconds = result
        if error is not None:
            failed[name] = error
        if on_done is not None:
            on_done(name, error, seconds, count, total)

    if scheduler is not None:
        from synth.cluster import run_on_cluster

        counter = iter(range(1, total + 1))
        with _stopped_by_sigterm():  # a LocalCluster's workers close with the client
            run_on_cluster(
                todo, out, scheduler=scheduler, jobs=jobs, done=lambda r: done(r, next(counter))
            )
        return failed

    if jobs <= 1:
        for count, spec in enumerate(todo, 1):
            done(_run_one(spec, str(out)), count)
        return failed

    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # netCDF/HDF5 is not thread-safe and a forked copy may hold its state: fresh processes.
    context = multiprocessing.get_context("forkserver")
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=context)
    try:
        with _stopped_by_sigterm():
            futures = [pool.submit(_run_one, spec, str(out)) for spec in todo]
            for count, future in enumerate(as_completed(futures), 1):
                done(future.result(), count)
    except BaseException:
        # Stopped (SIGTERM, Ctrl-C) or failed: the workers go too. Left to the pool's
        # own shutdown they would finish their sequences first, and a SIGTERMed
        # parent used to leave them running on without it. Their files are written
        # by rename, so a sequence cut short leaves none; a rerun resumes.
        _terminate(pool)
        raise
    pool.shutdown()
    return failed


class CampaignMismatch(ValueError):
    """A campaign directory already holds sequences planned with other parameters."""


class CampaignUnwritable(OSError):
    """The campaign's directory or manifest cannot be written; nothing was simulated."""


def check_plan(specs: list[SequenceSpec], out: Path) -> None:
    """Refuse to resume into a directory whose ``campaign.json`` planned its sequences otherwise.

    A rerun skips the files that exist, so another seed, preset or physics in
    the same directory would leave a campaign of two kinds under one manifest.
    A manifest written before a field existed holds that field's default.
    """
    path = out / "campaign.json"
    if not path.exists():
        return
    try:
        planned = {s["name"]: s for s in json.loads(path.read_text())["sequences"]}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CampaignMismatch(f"{path}: not a campaign manifest ({exc})") from None
    defaults = {f.name: f.default for f in dataclasses.fields(SequenceSpec)}
    for spec in specs:
        old = planned.get(spec.name)
        if old is None:
            continue
        differ = [
            f"{key} = {old.get(key, defaults[key])!r} (this run: {value!r})"
            for key, value in dataclasses.asdict(spec).items()
            if old.get(key, defaults[key]) != value
        ]
        if differ:
            raise CampaignMismatch(
                f"{path}: {spec.name} was planned with {', '.join(differ)}; a campaign "
                "directory holds one plan (use another --out)"
            )


class CampaignStopped(Exception):
    """The campaign was asked to stop (SIGTERM); the sequences written are whole."""


@contextlib.contextmanager
def _stopped_by_sigterm() -> Iterator[None]:
    """SIGTERM raises :class:`CampaignStopped` here (main thread only; elsewhere as is)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum: int, frame: Any) -> None:
        raise CampaignStopped("stopped by SIGTERM")

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _terminate(pool: Any) -> None:
    """Cancel what has not started and kill the pool's workers (what has started)."""
    # concurrent.futures has no public call for this before Python 3.14
    # (ProcessPoolExecutor.terminate_workers); its process table is the way to them,
    # read before shutdown clears it.
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()
    for process in processes:
        process.join(timeout=5)


def run_campaign_or_exit(
    specs: list[SequenceSpec],
    out_dir: str | os.PathLike[str],
    *,
    jobs: int = 1,
    scheduler: str | None = None,
    on_done: Callable[[str, str | None, float, int, int], None] | None = None,
) -> dict[str, str]:
    """:func:`run_campaign` for a command: a cluster's trouble is one line on stderr and an exit.

    Exit 2 when the output directory holds another plan or a scheduler is
    asked for without dask.distributed installed or the directory cannot be
    written, 1 when the scheduler is
    unreachable or went away (the files written are whole; a rerun resumes).
    """
    from gprwarn.exceptions import DistributedMissing, SchedulerLost

    try:
        return run_campaign(specs, out_dir, jobs=jobs, scheduler=scheduler, on_done=on_done)
    except (CampaignMismatch, CampaignUnwritable, DistributedMissing) as exc:
        sys.stderr.write(f"Error: {exc}\n")
        raise SystemExit(2) from None
    except CampaignStopped as exc:
        sys.stderr.write(f"Error: {exc}; the sequences written are whole, a rerun resumes\n")
        raise SystemExit(143) from None
    except SchedulerLost as exc:
        sys.stderr.write(f"Error: {exc}\n")
        raise SystemExit(1) from None


def progress_line(name: str, error: str | None, seconds: float, done: int, total: int) -> None:
    """Report one finished sequence on stderr: a bar on a terminal, a log line otherwise.

    On a terminal the bar is redrawn in place (ended by a newline once the
    last sequence is in); in a log (cron, a cluster job's output) every
    sequence gets one plain line. A failure always gets a line of its own.
    """
    if error:
        line = f"{done}/{total} {name}: FAILED {error}"
    else:
        line = f"{done}/{total} {name}: {seconds:.0f} s"
    if not sys.stderr.isatty():
        sys.stderr.write(line + "\n")
        sys.stderr.flush()
        return
    width = 30
    filled = int(width * done / max(total, 1))
    bar = f"[{'#' * filled}{'.' * (width - filled)}] {line}"
    # Erase what the last bar left; a failure line stays above the bar.
    sys.stderr.write("\r\033[K" + (bar + "\n" if error or done == total else bar))
    sys.stderr.flush()


@click.command()
@click.option("--sequences", type=click.IntRange(min=1), required=True, help="Sequences in all.")
@click.option("--seed", type=int, default=0, show_default=True, help="Campaign seed.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True)
@click.option("--blasts", type=click.IntRange(min=1), default=12, show_default=True)
@click.option("--quiet-fraction", type=click.FloatRange(0, 1), default=0.25, show_default=True)
@click.option("--quiet-epochs", type=click.IntRange(min=1), default=None, help="Default blasts+1.")
@click.option("--split", type=click.Choice(SPLITS), default="train", show_default=True)
@preset_option(
    "coarse", help="Scene preset; it sets the ranges of the particle radius (and K0 for default)."
)
@physics_option
@click.option(
    "--jobs",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="Worker processes on this machine (with --scheduler local: the cluster's workers).",
)
@click.option(
    "--scheduler",
    default=None,
    metavar="ADDRESS",
    help="Run on dask.distributed: a scheduler's address (tcp://host:8786) or 'local' "
    "(a LocalCluster of --jobs processes). Needs gprwarn[distributed].",
)
def campaign(
    sequences: int,
    seed: int,
    out: Path,
    blasts: int,
    quiet_fraction: float,
    quiet_epochs: int | None,
    split: str,
    preset_name: str,
    physics: str,
    jobs: int,
    scheduler: str | None,
) -> None:
    """Simulate a campaign of varied blast sequences and quiet sites (resumable)."""
    specs = plan(
        sequences,
        seed=seed,
        blasts=blasts,
        quiet_fraction=quiet_fraction,
        quiet_epochs=quiet_epochs,
        split=split,
        preset=preset_name,
        physics=physics,
    )
    try:
        check_plan(specs, out)
    except CampaignMismatch as exc:
        # click's own one line, "Error: ...", exit 2: the option conflicts with --out.
        conflict = click.ClickException(str(exc))
        conflict.exit_code = 2
        raise conflict from None
    skipped = sum((out / f"{s.name}.nc").exists() for s in specs)
    if skipped:
        click.echo(f"{skipped} of {len(specs)} sequences already in {out}, skipped")
    failed = run_campaign_or_exit(
        specs, out, jobs=jobs, scheduler=scheduler, on_done=progress_line
    )
    for name, error in sorted(failed.items()):
        click.echo(f"FAILED {name}: {error}", err=True)
    click.echo(f"{len(specs) - len(failed)} of {len(specs)} sequences in {out}")
    if failed:
        raise SystemExit(1)


if __name__ == "__main__":
    campaign()
