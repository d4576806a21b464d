"""Ingest: region, barcodes, features, warnings, idempotence, conflicts, order, broken files."""

from __future__ import annotations

import dataclasses
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from monitor_sites import epochs_of, site_survey

from gprwarn.core import Level, WarningSettings
from gprwarn.feature_names import DISTANCE_NAMES
from gprwarn.site.assess import reevaluate
from gprwarn.site.ingest import (
    REJECTED,
    STORED,
    UNCHANGED,
    expand_paths,
    ingest_file,
    ingest_paths,
)
from gprwarn.store import open_store
from gprwarn.survey import Survey, validate_survey, write_survey

DATA = Path(__file__).parent / "data"
#: A convergence that starts quiet and then closes the opening by up to 1.2 m.
CLOSING = (0.0, 0.0, 0.01, 0.02, 0.05, 0.1, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2)
#: Fewer perturbations than the default keep the tests fast; the band's
#: estimator itself is tested in test_rules.
FAST = WarningSettings(noise_samples=24)
#: Settings as ``gprwarn ingest`` stores them for a new site: the shipped model on, or off.
AS_SHIPPED = {
    "model on": WarningSettings(extra={"model": "default"}),
    "model off": WarningSettings(extra={"model": "none"}),
}


def _levels(store, site_id="site-a"):
    return [Level(s.level) for s in store.summaries(site_id)]


def _dump(db: Path) -> list[str]:
    with sqlite3.connect(db) as conn:
        return [line for line in conn.iterdump() if "ingested_at" not in line] + [
            repr(row) for row in conn.execute("SELECT * FROM epochs ORDER BY site_id, time_ns")
        ]


def _split(survey: Survey, parts: list[slice]) -> list[Survey]:
    return [epochs_of(survey, part) for part in parts]


@pytest.fixture
def closing_file(tmp_path):
    return write_survey(site_survey(convergence=CLOSING), tmp_path / "closing.nc")


def test_one_file_region_features_and_levels(tmp_path, closing_file):
    import persim  # the test extra has it

    from gprwarn.topology import barcodes, features

    with open_store(tmp_path / "db.sqlite") as store:
        result = ingest_file(store, closing_file, settings=FAST)
        assert (result.status, result.stored, result.site_id) == (STORED, len(CLOSING), "site-a")
        site = store.get_site("site-a")
        survey = site_survey(convergence=CLOSING)
        # The region: the 42 blocks nearest the opening centre on the reference, by brute force.
        distance = np.linalg.norm(survey.positions[0] - survey.opening.center, axis=1)
        nearest = set(survey.block_ids[np.argsort(distance)[:42]].tolist())
        assert set(site.region_ids.tolist()) == nearest and len(site.region_ids) == 42
        records = store.epochs("site-a")
        assert [r.event for r in records] == list(range(len(CLOSING)))
        # Stored enough to recompute the features without the file.
        for r in records:
            cloud = r.region_positions[np.isfinite(r.region_positions).all(axis=1)]
            again = features(
                barcodes(cloud),
                long_threshold=site.reference["long_threshold"],
                filter_value=site.reference["filter_value"],
            )
            stored = {k: v for k, v in r.features.items() if k not in DISTANCE_NAMES}
            assert again == pytest.approx(stored, nan_ok=True)
            # The distances to the reference epoch's diagrams, by persim (a second library).
            for dim in (0, 1):
                ours = r.diagrams[dim][np.isfinite(r.diagrams[dim]).all(axis=1)]
                theirs = records[0].diagrams[dim]
                theirs = theirs[np.isfinite(theirs).all(axis=1)]
                expected = persim.bottleneck(ours, theirs)
                assert r.features[f"h{dim}_bottleneck_reference"] == pytest.approx(expected)
        levels = _levels(store)
    assert levels[0] == Level.OK and levels[-1] == Level.CRITICAL
    # The level never falls back while the opening keeps closing beyond the band.
    first_warning = levels.index(Level.WARNING)
    assert all(x in (Level.WARNING, Level.CRITICAL) for x in levels[first_warning:])
    assert levels.index(Level.CRITICAL) > first_warning
    # CRITICAL before the rock has moved 1 m into the opening.
    assert CLOSING[levels.index(Level.CRITICAL)] < 1.0


def test_same_file_is_unchanged_and_same_epochs_are_skipped(tmp_path, closing_file):
    db = tmp_path / "db.sqlite"
    with open_store(db) as store:
        ingest_file(store, closing_file, settings=FAST)
    before = _dump(db)
    with open_store(db) as store:
        again = ingest_file(store, closing_file, settings=FAST)
        assert again.status == UNCHANGED
        # The same epochs in a different file (other bytes: netCDF classic).
        copy = write_survey(site_survey(convergence=CLOSING), tmp_path / "copy.nc", classic=True)
        other = ingest_file(store, copy, settings=FAST)
        assert (other.status, other.stored, other.skipped) == (STORED, 0, len(CLOSING))
    after = _dump(db)
    assert [x for x in after if "copy.nc" not in x] == before


def test_conflicting_epoch_is_refused_unless_replace(tmp_path, closing_file):
    db = tmp_path / "db.sqlite"
    with open_store(db) as store:
        ingest_file(store, closing_file, settings=FAST)
    before = _dump(db)
    changed = site_survey(convergence=CLOSING, seed=99)  # same epochs, other noise
    path = write_survey(changed, tmp_path / "changed.nc")
    with open_store(db) as store:
        refused = ingest_file(store, path, settings=FAST)
    assert refused.status == REJECTED
    assert str(path) in refused.message and "x/y" in refused.message
    assert "--replace" in refused.message and "closing.nc" in refused.message
    assert _dump(db) == before
    with open_store(db) as store:
        replaced = ingest_file(store, path, replace=True, settings=FAST)
        assert (replaced.status, replaced.replaced) == (STORED, len(CLOSING))
        digests = store.epoch_digests("site-a", [r.time_ns for r in store.epochs("site-a")])
        assert [d for d, _ in digests.values()] == [
            changed.epoch_digest(i) for i in range(len(CLOSING))
        ]
        # The old file no longer describes the store, so it is not skipped as unchanged.
        assert ingest_file(store, closing_file, settings=FAST).status == REJECTED


def test_out_of_order_files_give_the_in_order_levels(tmp_path):
    survey = site_survey(convergence=CLOSING)
    whole = write_survey(survey, tmp_path / "whole.nc")
    parts = _split(survey, [slice(0, 4), slice(8, 12), slice(4, 8)])
    files = [write_survey(p, tmp_path / f"part{i}.nc") for i, p in enumerate(parts)]
    with open_store(tmp_path / "a.sqlite") as a, open_store(tmp_path / "b.sqlite") as b:
        ingest_file(a, whole, settings=FAST)
        for f in files:
            assert ingest_file(b, f, settings=FAST).status == STORED
        assert [s.time_ns for s in b.summaries("site-a")] == sorted(
            s.time_ns for s in a.summaries("site-a")
        )
        assert _levels(a) == _levels(b)
        assert [s.findings for s in a.summaries("site-a")] == [
            s.findings for s in b.summaries("site-a")
        ]


def test_reevaluate_from_the_store_alone_reproduces_the_levels(tmp_path, closing_file):
    with open_store(tmp_path / "db.sqlite") as store:
        ingest_file(store, closing_file, settings=FAST)
        stored = [(s.level, s.findings) for s in store.summaries("site-a")]
        with store.transaction():
            store._conn.execute("UPDATE epochs SET level = 3, findings = '[]'")
            assert reevaluate(store, store.get_site("site-a")) == len(CLOSING)
        assert [(s.level, s.findings) for s in store.summaries("site-a")] == stored


def test_broken_corpus_in_a_batch(tmp_path, closing_file):
    broken = sorted((DATA / "broken").glob("*.nc"))
    assert len(broken) >= 10
    good = [closing_file, *sorted((DATA / "good").glob("*.nc"))]
    db = tmp_path / "db.sqlite"
    batch = [str(p) for pair in zip(good * 10, broken, strict=False) for p in pair]
    results = {r.path: r for r in ingest_paths(db, batch, settings=FAST)}
    for path in broken:
        r = results[str(path)]
        assert r.status == REJECTED
        expected = validate_survey(path)
        assert expected and r.message == "; ".join(str(v) for v in expected)
    for path in good:
        assert results[str(path)].status in (STORED, UNCHANGED)
    with open_store(db) as store:
        sources = {s.source for site in store.site_ids() for s in store.summaries(site)}
    assert sources == {str(p) for p in good}
    # And a broken file alone changes nothing in the store, byte for byte.
    before = _dump(db)
    for path in broken:
        with open_store(db) as store:
            assert ingest_file(store, path).status == REJECTED
    assert _dump(db) == before


def test_missing_blocks_make_unknown_not_a_warning(tmp_path):
    survey = site_survey(convergence=(0.0, 0.0, 0.0), missing=0.0)
    survey.positions[1, :, :] = np.nan
    survey.positions[1, :5, :] = survey.positions[0, :5, :]  # a few detected, far from the region
    path = write_survey(survey, tmp_path / "gappy.nc")
    with open_store(tmp_path / "db.sqlite") as store:
        assert ingest_file(store, path, settings=FAST).status == STORED
        second = store.summaries("site-a")[1]
    assert Level(second.level) == Level.UNKNOWN
    assert second.findings[0]["rule"] == "coverage"


@pytest.mark.parametrize("shipped", AS_SHIPPED)
@pytest.mark.parametrize("seed", [5, 6])
def test_quiet_site_never_leaves_ok(tmp_path, shipped, seed):
    """Noise only for 50 epochs (our generator; test_quiet_sample_* uses the simulator's)."""
    path = write_survey(site_survey(convergence=[0.0] * 50, seed=seed), tmp_path / "quiet.nc")
    with open_store(tmp_path / "db.sqlite") as store:
        ingest_file(store, path, settings=AS_SHIPPED[shipped])  # the band as shipped
        assert set(_levels(store)) == {Level.OK}


def _gappy_survey(convergence, missing, seed):
    """A survey whose reference epoch is complete and whose later epochs miss blocks."""
    gappy = site_survey(convergence=convergence, missing=missing, seed=seed)
    gappy.positions[0] = site_survey(convergence=convergence, seed=seed).positions[0]
    return gappy


@pytest.mark.parametrize("shipped", AS_SHIPPED)
def test_undetected_blocks_alone_never_leave_ok(tmp_path, shipped):
    """A quiet site with 8 % of its blocks undetected at random in every later epoch.

    One missing block of the ring moves the longest H1 bar by far more than the
    noise band; the drop is measured against the reference on the same blocks.
    """
    import ripser

    survey = _gappy_survey([0.0] * 30, missing=0.08, seed=11)
    path = write_survey(survey, tmp_path / "gappy-quiet.nc")
    with open_store(tmp_path / "db.sqlite") as store:
        ingest_file(store, path, settings=AS_SHIPPED[shipped])
        records = store.epochs("site-a")
        site = store.get_site("site-a")
    gappy = [r for r in records if r.n_missing]
    assert len(gappy) >= 20  # the test means something only if blocks are really missing
    reference_region = records[0].region_positions
    for record in gappy:
        seen = np.isfinite(record.region_positions).all(axis=1)
        # Independent value: dense ripser on the reference region less the missing blocks.
        h1 = ripser.ripser(reference_region[seen], maxdim=1)["dgms"][1]
        expected = float((h1[:, 1] - h1[:, 0]).max())
        assert record.features["reference_h1_longest_length"] == pytest.approx(expected, rel=1e-6)
    assert site.region_ids.size == 42
    assert {Level(r.level) for r in records} == {Level.OK}


@pytest.mark.parametrize("shipped", AS_SHIPPED)
def test_the_band_on_the_detected_blocks_keeps_a_gappy_quiet_site_ok(tmp_path, shipped):
    """The generator's site s16 with 15 % of blocks undetected, noise only.

    With the site's band alone one epoch (6 blocks missing) dropped 1.41 %
    against a 1.25 % edge: a false WARNING. On the blocks it detected, the band
    is wider; ingest estimates it where the site's band would alarm.
    """
    from gprwarn.core import SAME_BLOCKS_DROP_STD, Reference

    survey = site_survey(site_id="s16", convergence=[0.0] * 40, missing=0.15, seed=16)
    path = write_survey(survey, tmp_path / "gappy.nc")
    with open_store(tmp_path / "db.sqlite") as store:
        ingest_file(store, path, settings=AS_SHIPPED[shipped])
        records = store.epochs("s16")
        reference = Reference.from_dict(store.get_site("s16").reference)
    assert {Level(r.level) for r in records} <= {Level.OK, Level.UNKNOWN}
    widened = [r for r in records if SAME_BLOCKS_DROP_STD in r.features]
    assert widened  # the test means something only if the site's band alone alarmed
    # Independent value of the stored spread: dense ripser on the same perturbations
    # of the reference region less the undetected blocks (seed 0, 32 draws).
    import ripser

    def longest(cloud):
        h1 = ripser.ripser(cloud, maxdim=1)["dgms"][1]
        return float((h1[:, 1] - h1[:, 0]).max())

    region = np.asarray(reference.region_positions)
    sigma = reference.band.sigma
    for record in widened:
        cloud = region[np.isfinite(record.region_positions).all(axis=1)]
        rng = np.random.default_rng(0)
        length = longest(cloud)
        drops = [
            (length - longest(cloud + rng.normal(0, np.sqrt(2) * sigma, cloud.shape))) / length
            for _ in range(32)
        ]
        stored = record.features[SAME_BLOCKS_DROP_STD]
        assert stored == pytest.approx(np.std(drops, ddof=1), rel=1e-4)
        assert stored > reference.band.drop_std


def test_undetected_blocks_do_not_hide_convergence(tmp_path):
    path = write_survey(_gappy_survey(CLOSING, missing=0.05, seed=3), tmp_path / "gappy.nc")
    with open_store(tmp_path / "db.sqlite") as store:
        ingest_file(store, path, settings=FAST)
        levels = _levels(store)
    assert levels[:2] == [Level.OK, Level.OK]
    assert levels[-1] == Level.CRITICAL


@pytest.mark.parametrize("offset", [(1e6, 2e6)])
def test_huge_coordinate_offset_changes_nothing(tmp_path, offset):
    near = write_survey(site_survey(convergence=CLOSING), tmp_path / "near.nc")
    far = write_survey(site_survey(convergence=CLOSING, offset=offset), tmp_path / "far.nc")
    with open_store(tmp_path / "a.sqlite") as a, open_store(tmp_path / "b.sqlite") as b:
        ingest_file(a, near, settings=FAST)
        ingest_file(b, far, settings=FAST)
        la = [s.features["h1_longest_length"] for s in a.summaries("site-a")]
        lb = [s.features["h1_longest_length"] for s in b.summaries("site-a")]
        np.testing.assert_allclose(lb, la, rtol=1e-4)
        assert _levels(a) == _levels(b)


def test_three_d_and_classic_files_ingest(tmp_path):
    db = tmp_path / "db.sqlite"
    results = ingest_paths(db, [DATA / "good"], settings=FAST)
    assert {r.status for r in results} == {STORED}, [r.line() for r in results]
    with open_store(db) as store:
        for site_id in store.site_ids():
            positions = store.epochs(site_id)[0].region_positions
            assert positions.shape[1] in (2, 3)


def test_expand_paths_files_directories_globs(tmp_path):
    (tmp_path / "d" / "sub").mkdir(parents=True)
    for name in ("d/b.nc", "d/a.nc", "d/sub/c.nc", "d/notes.txt", "d/.hidden.nc"):
        (tmp_path / name).write_bytes(b"")
    got = expand_paths([tmp_path / "d", str(tmp_path / "d" / "*.nc"), tmp_path / "missing.nc"])
    names = [str(Path(p).relative_to(tmp_path)) for p in got]
    assert names == ["d/a.nc", "d/b.nc", "d/sub/c.nc", "missing.nc"]
    assert expand_paths([str(tmp_path / "none*.nc")]) == [str(tmp_path / "none*.nc")]
    by_glob = expand_paths([str(tmp_path / "d" / "s*"), str(tmp_path / "d" / "sub" / "c.nc")])
    assert [str(Path(p).relative_to(tmp_path)) for p in by_glob] == ["d/sub/c.nc"]


def test_the_walk_takes_nc_and_nc4_in_any_case_and_skips_hidden_entries_saying_so(tmp_path):
    top = tmp_path / "d"
    for name in (
        "a.nc",
        "B.NC",
        "c.nc4",
        "D.Nc4",
        "notes.txt",
        ".hidden.nc",
        ".git/x.nc",
        "sub/e.nc",
        "sub/.cache/f.nc",
    ):
        (top / name).parent.mkdir(parents=True, exist_ok=True)
        (top / name).write_bytes(b"")
    skipped: list[tuple[str, str]] = []
    got = expand_paths([top], on_skip=lambda path, why: skipped.append((path, why)))
    names = sorted(str(Path(p).relative_to(top)) for p in got)
    assert names == ["B.NC", "D.Nc4", "a.nc", "c.nc4", "sub/e.nc"]
    assert sorted((str(Path(p).relative_to(top)), why) for p, why in skipped) == [
        (".git", "hidden directory, not entered"),
        (".hidden.nc", "hidden file"),
        ("notes.txt", "not a survey file (*.nc, *.nc4)"),
        ("sub/.cache", "hidden directory, not entered"),
    ]
    # Named explicitly, a hidden or oddly named file is taken, and a hidden directory entered.
    assert expand_paths([top / ".hidden.nc", top / "notes.txt"]) == [
        str(top / ".hidden.nc"),
        str(top / "notes.txt"),
    ]
    assert expand_paths([top / ".git"]) == [str(top / ".git" / "x.nc")]


def test_missing_file_is_one_rejection(tmp_path):
    results = ingest_paths(tmp_path / "db.sqlite", [tmp_path / "nope.nc"])
    assert [r.status for r in results] == [REJECTED]
    assert "nope.nc" in results[0].message and "does not exist" in results[0].message


def test_two_jobs_store_what_one_job_stores(tmp_path):
    files = []
    for i in range(4):
        survey = site_survey(site_id=f"s{i}", convergence=CLOSING[:6], seed=i)
        files.append(write_survey(survey, tmp_path / f"s{i}.nc"))
    shutil.copy(files[0], tmp_path / "dupe.nc")
    files.append(tmp_path / "dupe.nc")
    one = ingest_paths(tmp_path / "one.sqlite", files, settings=FAST)
    two = ingest_paths(tmp_path / "two.sqlite", files, settings=FAST, jobs=2)
    assert sorted(r.stored for r in one) == sorted(r.stored for r in two)
    with open_store(tmp_path / "one.sqlite") as a, open_store(tmp_path / "two.sqlite") as b:
        for site_id in a.site_ids():
            sa, sb = a.summaries(site_id), b.summaries(site_id)
            assert [(s.time_ns, s.level, s.features) for s in sa] == [
                (s.time_ns, s.level, s.features) for s in sb
            ]


def test_coinciding_and_collinear_blocks_do_not_break_ingest(tmp_path):
    survey = site_survey(convergence=(0.0, 0.0, 0.0))
    region = np.argsort(np.linalg.norm(survey.positions[0], axis=1))[:42]
    survey.positions[1, region[1]] = survey.positions[1, region[0]]  # two blocks in one place
    survey.positions[2, region[:10], 1] = 0.0  # ten blocks on one line
    path = write_survey(survey, tmp_path / "odd.nc")
    with open_store(tmp_path / "db.sqlite") as store:
        assert ingest_file(store, path, settings=FAST).status == STORED
        summaries = store.summaries("site-a")
    assert len(summaries) == 3
    assert all(np.isfinite(s.features["h1_longest_length"]) for s in summaries)
    # Every region block is still one H0 bar, coinciding ones included.
    assert [s.features["h0_count"] for s in summaries] == [42.0, 42.0, 42.0]
    assert Level(summaries[0].level) == Level.OK


def test_blocks_lost_after_an_alarm_do_not_lower_it(tmp_path):
    survey = site_survey(convergence=(*CLOSING, 1.3, 1.4))
    region = np.argsort(np.linalg.norm(survey.positions[0], axis=1))[:42]
    survey.positions[-2:, region[:30]] = np.nan  # the crown fell: its blocks are gone
    path = write_survey(survey, tmp_path / "fell.nc")
    with open_store(tmp_path / "db.sqlite") as store:
        ingest_file(store, path, settings=FAST)
        summaries = store.summaries("site-a")
    assert Level(summaries[-3].level) == Level.CRITICAL
    for s in summaries[-2:]:
        assert Level(s.level) == Level.CRITICAL
        assert s.findings[0]["rule"] == "coverage" and "held" in s.findings[0]["reason"]


# ---------------------------------------------------------------- the simulator's samples

SAMPLES = Path(__file__).resolve().parents[1] / "samples"


@pytest.mark.parametrize("shipped", AS_SHIPPED)
def test_quiet_sample_never_leaves_ok(tmp_path, shipped):
    results = ingest_paths(
        tmp_path / "db.sqlite", [SAMPLES / "quiet20.nc"], settings=AS_SHIPPED[shipped]
    )
    assert [r.status for r in results] == [STORED]
    with open_store(tmp_path / "db.sqlite") as store:
        (site_id,) = store.site_ids()
        levels = _levels(store, site_id)
    assert len(levels) == 20 and set(levels) == {Level.OK}


@pytest.mark.slow
def test_quiet_simulated_site_never_leaves_ok_over_50_epochs(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "quiet50.nc"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "synth",
            "blast",
            "--preset",
            "coarse",
            "--blasts",
            "0",
            "--epochs",
            "50",
            "--seed",
            "3",
            "--site-id",
            "quiet50",
            "--out",
            str(out),
        ],
        check=True,
        capture_output=True,
    )
    for shipped, settings in AS_SHIPPED.items():
        with open_store(tmp_path / f"{shipped}.sqlite") as store:
            assert ingest_file(store, out, settings=settings).status == STORED
            levels = _levels(store, "quiet50")
        assert len(levels) == 50 and set(levels) == {Level.OK}, shipped


def _leaves_band(survey: Survey, region_ids: np.ndarray) -> int | None:
    """The first epoch whose longest H1 bar is beyond its noise band, computed apart.

    Straight from the file (not the store), with an independent, larger band
    estimate (256 perturbations, another seed) than the 64 ingest uses.
    """
    from gprwarn.noise import estimate_noise_band
    from gprwarn.site.records import reference_index
    from gprwarn.topology import barcodes, features, region_cloud

    ref = reference_index(survey)
    lengths = []
    for i in range(survey.n_epochs):
        cloud, _ = region_cloud(survey.positions[i], survey.block_ids, region_ids)
        lengths.append(features(barcodes(cloud))["h1_longest_length"])
    cloud, _ = region_cloud(survey.positions[ref], survey.block_ids, region_ids)
    band = estimate_noise_band(cloud, survey.uncertainty(ref), samples=256, seed=2024)
    drops = (lengths[ref] - np.asarray(lengths)) / lengths[ref]
    beyond = np.nonzero(drops > band.drop_high)[0]
    return int(beyond[0]) if beyond.size else None


@pytest.fixture(scope="module", params=list(AS_SHIPPED))
def blast_sample(tmp_path_factory, request):
    from gprwarn.survey import read_survey

    path = SAMPLES / "blast20.nc"
    survey = read_survey(path)
    db = tmp_path_factory.mktemp("blast") / "db.sqlite"
    with open_store(db) as store:
        settings = AS_SHIPPED[request.param]  # default thresholds, as shipped
        assert ingest_file(store, path, settings=settings).status == STORED
        site = store.get_site(survey.site_id)
        levels = [Level(s.level) for s in store.summaries(survey.site_id)]
    return survey, site, levels


def test_blast_sample_warns_no_later_than_one_epoch_after_the_band(blast_sample):
    survey, site, levels = blast_sample
    leave = _leaves_band(survey, site.region_ids)
    assert leave is not None, "the longest H1 bar never leaves its noise band"
    raised = [i for i, x in enumerate(levels) if x in (Level.WARNING, Level.CRITICAL)]
    assert raised and raised[0] <= leave + 1
    assert all(x == Level.OK for x in levels[: raised[0]])


def test_blast_sample_is_critical_before_the_crown_has_moved_1_m(blast_sample):
    survey, _, levels = blast_sample
    crown = survey.truth["truth_crown_displacement"]
    past_1m = int(np.argmax(crown > 1.0))
    assert crown[past_1m] > 1.0 and past_1m > 1, "the sample's crown must pass 1 m late enough"
    assert Level.CRITICAL in levels[:past_1m]
    # and stays at least at WARNING from the first CRITICAL on, while the roof keeps moving
    first = levels.index(Level.CRITICAL)
    assert all(x in (Level.WARNING, Level.CRITICAL) for x in levels[first:])


def test_a_batch_refers_the_site_to_its_event_0_whatever_the_order(tmp_path):
    survey = site_survey(convergence=CLOSING[:8])
    files = []
    for i, one in enumerate(_split(survey, [slice(i, i + 1) for i in range(8)])):
        files.append(write_survey(one, tmp_path / f"e{i}.nc"))
    serial = ingest_paths(tmp_path / "serial.sqlite", files, settings=FAST)
    parallel = ingest_paths(tmp_path / "par.sqlite", files[::-1], settings=FAST, jobs=2)
    # One process, paths in reverse: the later epochs wait for the event-0 file too
    # (they used to found the site on the last epoch).
    reverse = ingest_paths(tmp_path / "reverse.sqlite", files[::-1], settings=FAST)
    assert {r.status for r in serial} == {r.status for r in parallel} == {STORED}
    assert {r.status for r in reverse} == {STORED} and reverse[0].path == str(files[0])
    stores = [tmp_path / f"{name}.sqlite" for name in ("serial", "par", "reverse")]
    with open_store(stores[0]) as a, open_store(stores[1]) as b, open_store(stores[2]) as c:
        assert b.get_site("site-a").reference_ns == int(survey.times[0].astype(np.int64))
        assert a.get_site("site-a").reference == b.get_site("site-a").reference
        assert c.get_site("site-a").reference == a.get_site("site-a").reference
        assert _levels(a) == _levels(b) == _levels(c)


def test_an_older_natural_state_is_refused_until_the_site_is_forgotten(tmp_path):
    """A site founded, in an earlier run, on a file without event 0 cannot take its
    event-0 epoch later: it would be measured from a blasted state. Refused with
    one line that says what to do; after forgetting the site, in order, it is."""
    survey = site_survey(convergence=CLOSING[:8])
    early, late = _split(survey, [slice(0, 4), slice(4, 8)])
    early_path = write_survey(early, tmp_path / "early.nc")
    late_path = write_survey(late, tmp_path / "late.nc")
    with open_store(tmp_path / "db.sqlite") as store:
        # Founding on a file without event 0 now needs asking for (test_site_founding).
        result = ingest_file(store, late_path, settings=FAST, found_without_event_0=True)
        assert result.status == STORED
        before = [(s.time_ns, s.level) for s in store.summaries("site-a")]
        result = ingest_file(store, early_path, settings=FAST)
        assert result.status == REJECTED
        assert result.message.startswith(f"{early_path}: event: epoch ")
        assert "is event 0" in result.message and "gprwarn forget site-a" in result.message
        assert [(s.time_ns, s.level) for s in store.summaries("site-a")] == before
        with store.transaction():
            store.delete_site("site-a")
    results = ingest_paths(tmp_path / "db.sqlite", [late_path, early_path], settings=FAST)
    assert {r.status for r in results} == {STORED}
    with open_store(tmp_path / "db.sqlite") as store:
        assert store.get_site("site-a").reference_ns == int(survey.times[0].astype(np.int64))


def test_interleave_takes_directories_in_turn_keeping_their_order():
    from gprwarn.site.ingest import _interleave

    files = ["a/1.nc", "a/2.nc", "a/3.nc", "b/1.nc", "c/1.nc", "c/2.nc"]
    out = _interleave(files)
    assert out == ["a/1.nc", "b/1.nc", "c/1.nc", "a/2.nc", "c/2.nc", "a/3.nc"]
    assert sorted(out) == sorted(files) and _interleave([]) == []


# ---------------------------------------------------------------- issue 13


def _without_sigma(survey: Survey) -> Survey:
    return dataclasses.replace(survey, position_sigma=None)


def test_position_sigma_is_used_only_where_the_file_gives_none(tmp_path):
    from click.testing import CliRunner

    from gprwarn.cli import main

    bare = write_survey(_without_sigma(site_survey(site_id="bare")), tmp_path / "bare.nc")
    own = write_survey(site_survey(site_id="own", sigma=0.03), tmp_path / "own.nc")
    db = tmp_path / "db.sqlite"
    args = ["ingest", "--db", str(db), "--model", "none", "--position-sigma", "0.02"]
    result = CliRunner().invoke(main, [*args, str(bare), str(own)])
    assert result.exit_code == 0, result.output
    with open_store(db) as store:
        bare_epochs, own_epochs = store.epochs("bare"), store.epochs("own")
        assert store.get_site("bare").reference["band"] is not None
        assert {Level(s.level) for s in store.summaries("bare")} == {Level.OK}
    assert {e.sigma for e in bare_epochs} == {0.02}  # stored per epoch, as the file's would be
    assert {e.sigma for e in own_epochs} == {0.03}  # the file's own wins
    # The same epoch as if the file had said position_sigma = 0.02 itself.
    said = dataclasses.replace(_without_sigma(site_survey(site_id="bare")), position_sigma=0.02)
    assert [e.digest for e in bare_epochs] == [said.epoch_digest(i) for i in range(3)]
    # Without the option the same file founds a site that can never leave UNKNOWN.
    with open_store(tmp_path / "other.sqlite") as store:
        ingest_file(store, bare, settings=FAST)
        assert {Level(s.level) for s in store.summaries("bare")} == {Level.UNKNOWN}
    result = CliRunner().invoke(main, [*args[:-1], "0", str(bare)])
    assert result.exit_code == 2  # 0 is "exact", refused as in a file


def test_a_conflict_names_the_variables_that_differ(tmp_path):
    survey = site_survey(convergence=(0.0, 0.0, 0.0))
    db = tmp_path / "db.sqlite"
    with open_store(db) as store:
        ingest_file(store, write_survey(survey, tmp_path / "first.nc"), settings=FAST)
    other_sigma = dataclasses.replace(survey, position_sigma=0.03)
    other_event = dataclasses.replace(survey, events=survey.events + 1)
    other_rock = site_survey(convergence=(0.0, 0.0, 0.0), seed=5)
    cases = {"sigma": other_sigma, "event": other_event, "rock": other_rock}
    named = {}
    with open_store(db) as store:
        for case, changed in cases.items():
            result = ingest_file(
                store, write_survey(changed, tmp_path / f"{case}.nc"), settings=FAST
            )
            assert result.status == REJECTED and "--replace" in result.message
            named[case] = result.message.split(": ")[1]
    assert named == {"sigma": "position_sigma", "event": "event", "rock": "x/y"}


def test_each_breach_of_a_rejected_file_is_its_own_line(tmp_path):
    import netCDF4
    from click.testing import CliRunner

    from gprwarn.cli import main

    path = write_survey(site_survey(), tmp_path / "two.nc")
    with netCDF4.Dataset(path, "a") as nc:
        nc.delncattr("site_id")
        nc.position_sigma = -1.0
    result = CliRunner().invoke(main, ["ingest", "--db", str(tmp_path / "db.sqlite"), str(path)])
    assert result.exit_code == 1
    rejected = [line for line in result.stderr.splitlines() if line.startswith("REJECTED")]
    assert rejected == [f"REJECTED {v}" for v in validate_survey(path)]
    assert len(rejected) == 2
