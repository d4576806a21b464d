"""A site's reference epoch: one that rings no loop, or misses too many blocks, founds no site.

Each case once through ingest (the file is rejected with one line naming the
rule, the rest of the batch is stored) and once through ``gprwarn validate``
(the same rule, exit 1); and a noise band too wide to see a convergence is a
finding of its own.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from click.testing import CliRunner
from monitor_sites import site_survey

from gprwarn.cli import main
from gprwarn.core import Level, WarningSettings
from gprwarn.site.ingest import REJECTED, STORED, ingest_file, ingest_paths
from gprwarn.store import open_store
from gprwarn.survey import Survey, write_survey

FAST = WarningSettings(noise_samples=24, extra={"model": "none"})
#: Wall convergence up to 1.03 m, a tenth of the tests' 10.3 m radius.
TEN_PERCENT = (0.0, 0.0, 0.26, 0.52, 0.77, 1.03, 1.03, 1.03)


def _blocks(survey: Survey, keep: np.ndarray) -> Survey:
    return dataclasses.replace(
        survey, block_ids=survey.block_ids[keep], positions=survey.positions[:, keep].copy()
    )


def ring_survey(convergence=(0.0, 0.0, 0.0), blocks: int = 40, **kwargs) -> Survey:
    """A file of only the ``blocks`` blocks nearest the opening: its ring, nothing behind it."""
    survey = site_survey(convergence=convergence, **kwargs)
    nearest = np.argsort(np.linalg.norm(survey.positions[0], axis=1))[:blocks]
    return _blocks(survey, nearest)


def hide_sector(survey: Survey, count: int, start: float = 0.0) -> Survey:
    """The reference (epoch 0) misses ``count`` neighbouring blocks, from angle ``start`` on."""
    angle = np.arctan2(survey.positions[0, :, 1], survey.positions[0, :, 0])
    hidden = np.argsort((angle - start) % (2 * np.pi))[:count]
    positions = survey.positions.copy()
    positions[0, hidden] = np.nan
    return dataclasses.replace(survey, positions=positions)


def _loopless() -> dict[str, tuple[Survey, WarningSettings]]:
    grid = site_survey(convergence=(0.0, 0.0, 0.0), site_id="bad")
    radius = np.linalg.norm(grid.positions[0], axis=1)
    collinear = grid.positions.copy()
    collinear[:, :, 1] = 0.0
    half = ring_survey(site_id="bad")
    half.positions[0, half.positions[0, :, 1] < 0] = np.nan
    return {
        "2 blocks": (_blocks(grid, np.argsort(radius)[:2]), FAST),
        "3 blocks": (_blocks(grid, np.argsort(radius)[:3]), FAST),
        "collinear blocks": (dataclasses.replace(grid, positions=collinear), FAST),
        "arch over the crown only": (
            _blocks(grid, np.nonzero(grid.positions[0, :, 1] > 0)[0]),
            FAST,
        ),
        "half the ring undetected": (half, FAST),
        "--region-size 3 on a good ring": (grid, dataclasses.replace(FAST, region_size=3)),
    }


LOOPLESS = _loopless()


@pytest.mark.parametrize("case", sorted(LOOPLESS))
def test_a_reference_without_a_loop_is_rejected_and_the_batch_goes_on(tmp_path, case):
    survey, settings = LOOPLESS[case]
    bad = write_survey(survey, tmp_path / "a_bad.nc")
    good = write_survey(site_survey(site_id="good"), tmp_path / "b_good.nc")
    results = {
        r.path: r for r in ingest_paths(tmp_path / "db.sqlite", [bad, good], settings=settings)
    }
    rejected = results[str(bad)]
    assert rejected.status == REJECTED
    assert "no loop around the opening" in rejected.message or "undetected" in rejected.message
    lines = rejected.line().splitlines()
    assert all(line.startswith(f"REJECTED {bad}: x/y: ") for line in lines), lines
    if case != "--region-size 3 on a good ring":  # the good site is made with those settings too
        assert results[str(good)].status == STORED
    with open_store(tmp_path / "db.sqlite") as store:
        assert "bad" not in store.site_ids()
    # validate reports the same rule, and fails the file.
    args = ["validate", str(bad), "--region-size", str(settings.region_size)]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 1, result.output
    invalid = [line for line in result.output.splitlines() if line.startswith("INVALID ")]
    assert [f"INVALID {line.removeprefix('REJECTED ')}" for line in lines] == invalid


def test_a_loop_needs_four_blocks_and_says_so(tmp_path):
    survey, settings = LOOPLESS["3 blocks"]
    with open_store(tmp_path / "db.sqlite") as store:
        result = ingest_file(store, write_survey(survey, tmp_path / "three.nc"), settings=settings)
    assert result.status == REJECTED
    assert "region has 3 blocks" in result.message and "at least 4" in result.message


@pytest.mark.parametrize("undetected", [10, 11, 12])
@pytest.mark.parametrize("one_epoch_reference", [False, True], ids=["one file", "two files"])
def test_a_weak_reference_does_not_read_ok_silently(tmp_path, undetected, one_epoch_reference):
    """10-12 of the ring's 40 blocks undetected in the reference, then a 10 % convergence."""
    complete = ring_survey(TEN_PERCENT)
    with open_store(tmp_path / "complete.sqlite") as store:
        ingest_file(store, write_survey(complete, tmp_path / "complete.nc"), settings=FAST)
        # The same data with a complete reference do alarm: the convergence is real.
        assert Level(store.summaries("site-a")[-1].level) == Level.CRITICAL
    weak = hide_sector(complete, undetected)
    files = [weak]
    if one_epoch_reference:  # the reference alone in its file: no later epoch locates its gaps
        files = [
            dataclasses.replace(
                weak,
                times=weak.times[part],
                positions=weak.positions[part],
                events=weak.events[part],
                truth={},
            )
            for part in (slice(0, 1), slice(1, None))
        ]
    paths = [write_survey(f, tmp_path / f"weak{i}.nc") for i, f in enumerate(files)]
    results = ingest_paths(tmp_path / "weak.sqlite", paths, settings=FAST)
    assert results[0].status == REJECTED and str(paths[0]) in results[0].message
    with open_store(tmp_path / "weak.sqlite") as store:
        levels = [Level(s.level) for s in store.summaries("site-a")]
    # Whatever later files found instead, no converged epoch reads OK.
    converged = levels[-3:] if levels else []
    assert Level.OK not in converged


def test_a_noise_band_too_wide_to_see_a_convergence_is_a_finding(tmp_path):
    """30 cm uncertainty on 5 m blocks: a 14 % band, CRITICAL only beyond a 43 % drop."""
    survey = site_survey(convergence=(0.0, 0.0, 0.2, 0.4), sigma=0.3)
    with open_store(tmp_path / "db.sqlite") as store:
        assert (
            ingest_file(store, write_survey(survey, tmp_path / "coarse.nc"), settings=FAST).status
            == STORED
        )
        band = store.get_site("site-a").reference["band"]
        summaries = store.summaries("site-a")
    assert 3 * band["drop_high"] > 0.3  # independently of the rule: the premise holds
    for summary in summaries:
        assert Level(summary.level) != Level.OK
        rules = {f["rule"] for f in summary.findings}
        assert Level(summary.level) != Level.UNKNOWN or "noise_band" in rules
    # A complete reference at 2 cm keeps its band and its OK.
    quiet = site_survey(convergence=(0.0, 0.0, 0.0), site_id="quiet")
    with open_store(tmp_path / "db.sqlite") as store:
        ingest_file(store, write_survey(quiet, tmp_path / "quiet.nc"), settings=FAST)
        assert {Level(s.level) for s in store.summaries("quiet")} == {Level.OK}
