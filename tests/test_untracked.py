"""Untracked surveys (``block_tracking = "none"``, issue 20): sites warned from the topology alone.

A block column of such a file is only a slot of its epoch. The site's region
is chosen again in every epoch by geometry, its noise band with it, its
movement key is off and its learned model is one trained on untracked sites;
the store keeps the tracking a site was founded with and refuses a file of the
other.
"""

from __future__ import annotations

import json
from pathlib import Path

import netCDF4
import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from monitor_sites import site_survey
from test_ingest import CLOSING, FAST, _levels

from gprwarn.cli import main
from gprwarn.core import Level, WarningSettings
from gprwarn.site.ingest import REJECTED, STORED, ingest_file
from gprwarn.store import open_store
from gprwarn.survey import Survey, read_survey, write_survey


def _shuffled(survey: Survey, seed: int) -> Survey:
    """The survey with each epoch's rows permuted: same positions, ids meaning nothing.

    Made by hand, without synth's helper, so that the test of the bug runs on
    a checkout from before untracked surveys existed.
    """
    rng = np.random.default_rng(seed)
    positions = np.stack([p[rng.permutation(len(p))] for p in survey.positions])
    return Survey(**{**survey.__dict__, "positions": positions})


def _untracked_file(survey: Survey, path: Path, seed: int = 0) -> Path:
    """A file of the shuffled survey that says its blocks are untracked."""
    write_survey(_shuffled(survey, seed), path)
    with netCDF4.Dataset(path, "a") as ds:
        ds.setncattr("block_tracking", "none")
    return path


def _run(*args: str):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


# ---------------------------------------------------------------- the case


def test_a_shuffled_quiet_site_read_as_tracked_is_alarmed(tmp_path):
    """The issue's symptom: read as tracked, shuffled ids make a quiet site alarm."""
    survey = _shuffled(site_survey(convergence=[0.0] * 20, seed=5), seed=1)
    path = write_survey(survey, tmp_path / "shuffled.nc")
    with open_store(tmp_path / "db.sqlite") as store:
        ingest_file(store, path, settings=FAST)
        levels = _levels(store)[1:]
    alarmed = sum(level in (Level.WARNING, Level.CRITICAL) for level in levels)
    assert alarmed >= 0.8 * len(levels)


@pytest.mark.parametrize("model", ["default", "none"])
@pytest.mark.parametrize("seed", [5, 6])
def test_a_shuffled_quiet_site_said_untracked_is_never_alarmed(tmp_path, model, seed):
    """The same rock said untracked: OK on every epoch, as shipped (model asked for or not)."""
    survey = site_survey(convergence=[0.0] * 40, seed=seed)
    path = _untracked_file(survey, tmp_path / "untracked.nc", seed=seed)
    with open_store(tmp_path / "db.sqlite") as store:
        result = ingest_file(store, path, settings=WarningSettings(extra={"model": model}))
        assert result.status == STORED, result.message
        assert set(_levels(store)) == {Level.OK}


@pytest.mark.parametrize("seed", [1, 11])
def test_undetected_blocks_of_an_untracked_quiet_site_raise_no_alarm(tmp_path, seed):
    """8 % of the blocks undetected at random in every epoch, as shipped.

    No identities to compare the reference on the same blocks with: the
    longest bar's death carries the drop, not its birth, and a block the
    reference missed is kept out of later regions. Seed 1's reference misses
    five ring blocks; taking them in alarmed 12 of its 29 later epochs.
    """
    survey = site_survey(convergence=[0.0] * 30, seed=seed, missing=0.08)
    path = _untracked_file(survey, tmp_path / "gappy.nc", seed=2)
    with open_store(tmp_path / "db.sqlite") as store:
        ingest_file(store, path, settings=WarningSettings())
        levels = _levels(store)
        missing = [s.n_missing for s in store.summaries("site-a")]
    assert sum(m > 0 for m in missing) >= 10  # blocks really are missing from the region
    assert set(levels) == {Level.OK}


def test_an_untracked_closing_site_is_critical_no_later_than_the_tracked_one(tmp_path):
    tracked = site_survey(convergence=CLOSING)
    with open_store(tmp_path / "db.sqlite") as store:
        ingest_file(store, write_survey(tracked, tmp_path / "t.nc"), settings=FAST)
        first_tracked = _levels(store).index(Level.CRITICAL)
    untracked = Survey(**{**tracked.__dict__, "site_id": "site-u"})
    with open_store(tmp_path / "db.sqlite") as store:
        ingest_file(store, _untracked_file(untracked, tmp_path / "u.nc"), settings=FAST)
        levels = _levels(store, "site-u")
    assert levels[0] == Level.OK
    assert Level.CRITICAL in levels
    assert levels.index(Level.CRITICAL) <= first_tracked + 1
    assert levels[-1] == Level.CRITICAL


# ---------------------------------------------------------------- the per-epoch region


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1))
def test_an_epochs_features_do_not_depend_on_its_slots(seed):
    """Permuting an untracked epoch's slots changes neither its region nor its features."""
    from gprwarn.site.records import epoch_record, new_site

    rng = np.random.default_rng(seed)
    survey = site_survey(convergence=(0.0, 0.3), seed=seed % 97, missing=0.05)
    survey = Survey(**{**survey.__dict__, "block_tracking": "none"})
    site = new_site(survey, WarningSettings(noise_samples=4))
    permuted = Survey(
        **{
            **survey.__dict__,
            "positions": np.stack([p[rng.permutation(len(p))] for p in survey.positions]),
        }
    )
    for index in range(survey.n_epochs):
        a = epoch_record(survey, index, site, "d", "s", "h")
        b = epoch_record(permuted, index, site, "d", "s", "h")
        assert a.features == b.features
        assert a.n_missing == b.n_missing
        assert np.array_equal(a.region_positions, b.region_positions, equal_nan=True)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1))
def test_a_sites_noise_band_does_not_depend_on_the_reference_slots(seed):
    """The band's noise draws follow the blocks, not the order a file dealt them into."""
    from gprwarn.site.records import new_site

    rng = np.random.default_rng(seed)
    survey = site_survey(convergence=(0.0,), seed=seed % 97, missing=0.05)
    survey = Survey(**{**survey.__dict__, "block_tracking": "none"})
    permuted = Survey(
        **{**survey.__dict__, "positions": survey.positions[:, rng.permutation(survey.n_blocks)]}
    )
    a = new_site(survey, WarningSettings(noise_samples=8)).reference
    b = new_site(permuted, WarningSettings(noise_samples=8)).reference
    assert a["band"] == b["band"]


def test_the_region_is_the_blocks_nearest_the_opening_in_each_epoch(tmp_path):
    """Against a brute-force choice from the file's own positions: the nearest blocks among
    those within the match radius of a reference block or inside the opening."""
    survey = site_survey(convergence=(0.0, 0.5, 3.0), seed=3, missing=0.1)
    path = _untracked_file(survey, tmp_path / "u.nc", seed=4)
    read = read_survey(path)
    with open_store(tmp_path / "db.sqlite") as store:
        ingest_file(store, path, settings=FAST)
        records = store.epochs("site-a")
        site = store.get_site("site-a")
    assert site is not None and site.region_ids.size == 0
    match = site.reference["match_radius"]
    center = np.array([read.opening.center_x, read.opening.center_y])
    reference = read.positions[0][np.isfinite(read.positions[0]).all(axis=1)]
    ring = np.sort(np.linalg.norm(reference - center, axis=1))[:42]
    left_out = 0
    for epoch, record in zip(read.positions, records, strict=True):
        detected = epoch[np.isfinite(epoch).all(axis=1)]
        gap = np.linalg.norm(detected[:, None] - reference[None], axis=2).min(axis=1)
        radius = np.linalg.norm(detected - center, axis=1)
        seen = (gap <= match) | (radius < ring[0] - match)
        left_out += int((~seen & (radius < ring[-1])).sum())
        expected = np.sort(radius[seen])[:42]
        got = np.linalg.norm(record.region_positions - center, axis=1)
        assert np.allclose(np.sort(got), expected)
    assert left_out > 0  # blocks the reference missed: the rule was exercised


def test_untracked_coverage_counts_the_blocks_inside_the_reference_region(tmp_path):
    """Which blocks went undetected is unknown; how many fewer lie in the region's circle is."""
    survey = site_survey(convergence=(0.0, 0.0, 0.0), seed=2)
    center = np.zeros(2)
    distance = np.linalg.norm(survey.positions[1] - center, axis=1)
    nearest = np.argsort(distance)[:42]
    survey.positions[1, nearest[::3]] = np.nan  # 14 of the 42 ring blocks lost
    survey.positions[2, nearest[:2]] = np.nan  # 2 lost: within the coverage rule's 25 %
    path = _untracked_file(survey, tmp_path / "u.nc")
    with open_store(tmp_path / "db.sqlite") as store:
        ingest_file(store, path, settings=FAST)
        summaries = store.summaries("site-a")
    # Independently: the circle half-way between the reference's 42nd and 43rd blocks.
    ref = np.sort(np.linalg.norm(survey.positions[0] - center, axis=1))
    circle = 0.5 * (ref[41] + ref[42])
    counted = [
        int((np.linalg.norm(p - center, axis=1)[np.isfinite(p).all(axis=1)] <= circle).sum())
        for p in survey.positions
    ]
    assert [s.n_missing for s in summaries] == [max(42 - c, 0) for c in counted]
    # noise moves a block or two across the circle, no more
    for summary, lost in zip(summaries, (0, 14, 2), strict=True):
        assert abs(summary.n_missing - lost) <= 2
    assert Level(summaries[1].level) == Level.UNKNOWN
    assert summaries[1].findings[0]["rule"] == "coverage"
    assert Level(summaries[2].level) == Level.OK


# ---------------------------------------------------------------- what the site says


@pytest.fixture
def untracked_store(tmp_path):
    db = tmp_path / "db.sqlite"
    path = _untracked_file(site_survey(site_id="u", convergence=[0.0] * 4), tmp_path / "u.nc")
    tracked = write_survey(site_survey(site_id="t", convergence=[0.0] * 4), tmp_path / "t.nc")
    assert _run("ingest", "--db", str(db), str(path), str(tracked)).exit_code == 0
    return db


def test_the_movement_key_is_off_and_says_why(untracked_store):
    rows = json.loads(_run("history", "--db", str(untracked_store), "u", "--json").stdout)
    for row in rows:
        assert row["level"] == "OK"
        assert "movement: off: the blocks are untracked" in row["reason"]
        assert not any(k.startswith("move_") for k in row)


def test_an_untracked_site_is_warned_by_the_model_trained_on_untracked_sites(untracked_store):
    from gprwarn.core import WarningSettings as Settings
    from gprwarn.site.assess import site_rules

    settings = json.loads(_run("site", "--db", str(untracked_store), "u", "--json").stdout)
    assert settings["warning"]["model"] == "default-untracked"
    shipped = json.loads(_run("site", "--db", str(untracked_store), "t", "--json").stdout)
    assert shipped["warning"]["model"] == "default"
    with open_store(untracked_store, create=False) as store:
        for site, tracking in (("u", "none"), ("t", "tracked")):
            stored = Settings.from_dict(store.get_reference(site)[1])
            models = [r.model for r in site_rules(stored) if hasattr(r, "model")]
            assert [m.block_tracking for m in models] == [tracking]


def test_asking_again_for_the_default_model_is_what_an_untracked_site_has(tmp_path):
    """`--model default` on a later ingest is the site's own setting, not one it refuses."""
    db = tmp_path / "db.sqlite"
    survey = site_survey(site_id="u", convergence=[0.0] * 4)
    first = _untracked_file(survey, tmp_path / "u.nc")
    assert _run("ingest", "--db", str(db), str(first)).exit_code == 0
    later = Survey(**{**survey.__dict__, "times": survey.times + np.timedelta64(30, "D")})
    second = _untracked_file(later, tmp_path / "u2.nc", seed=3)
    same = _run("ingest", "--db", str(db), "--model", "default", str(second))
    assert same.exit_code == 0 and "default-untracked" not in same.output, same.output
    later = Survey(**{**survey.__dict__, "times": survey.times + np.timedelta64(60, "D")})
    third = _untracked_file(later, tmp_path / "u3.nc", seed=4)
    other = _run("ingest", "--db", str(db), "--model", "none", str(third))
    assert other.exit_code == 0
    assert "--model none (the site's: default-untracked)" in other.output, other.output


def test_a_tracked_model_file_leaves_an_untracked_site_to_the_rules(tmp_path):
    from gprwarn.learn.rule import default_model_path

    db = tmp_path / "db.sqlite"
    path = _untracked_file(site_survey(site_id="u", convergence=[0.0] * 4), tmp_path / "u.nc")
    model = str(default_model_path())  # trained on tracked sites
    assert _run("ingest", "--db", str(db), "--model", model, str(path)).exit_code == 0
    settings = json.loads(_run("site", "--db", str(db), "u", "--json").stdout)
    assert settings["warning"]["model"] == "none"


def test_status_and_history_say_which_sites_are_untracked(untracked_store):
    rows = json.loads(_run("status", "--db", str(untracked_store), "--json").stdout)
    assert {r["site_id"]: r["block_tracking"] for r in rows} == {"t": "tracked", "u": "none"}
    text = _run("status", "--db", str(untracked_store)).stdout.splitlines()
    assert [line.split(":")[0] for line in text] == ["OK t", "OK u, untracked"]
    for site, tracking in (("t", "tracked"), ("u", "none")):
        history = json.loads(_run("history", "--db", str(untracked_store), site, "--json").stdout)
        assert {row["block_tracking"] for row in history} == {tracking}
    csv = _run("history", "--db", str(untracked_store), "u", "--csv").stdout.splitlines()
    assert "block_tracking" in csv[0].split(",")


def test_the_report_says_the_site_is_untracked(untracked_store, tmp_path):
    result = _run("report", "--db", str(untracked_store), "u", "-o", str(tmp_path / "r"))
    assert result.exit_code == 0, result.output
    index = (tmp_path / "r" / "index.html").read_text()
    assert "untracked blocks (block_tracking = none)" in index
    # what warns it: the untracked model beside the rules, as `gprwarn site` says
    assert "no movement key, the rules and the model default-untracked" in index
    assert "the rules alone" not in index


# ---------------------------------------------------------------- the store keeps the mode


@pytest.mark.parametrize("founded", ["tracked", "none"])
def test_a_site_refuses_a_file_of_the_other_tracking(tmp_path, store_url, founded):
    """On both backends: one line naming the file, the attribute and the rule; nothing stored."""
    first = site_survey(convergence=(0.0, 0.0))
    later = site_survey(convergence=(0.0, 0.0, 0.0, 0.0), seed=1)
    later = Survey(
        **{
            k: (v[2:] if k in ("times", "positions", "events") else v)
            for k, v in later.__dict__.items()
        }
        | {"truth": {}}
    )

    def make(survey: Survey, tracking: str, name: str) -> Path:
        if tracking == "none":
            return _untracked_file(survey, tmp_path / name)
        return write_survey(survey, tmp_path / name)

    other = "none" if founded == "tracked" else "tracked"
    with open_store(store_url) as store:
        assert ingest_file(store, make(first, founded, "a.nc"), settings=FAST).status == STORED
        path = make(later, other, "b.nc")
        result = ingest_file(store, path, settings=FAST)
        assert result.status == REJECTED
        assert result.message == (
            f"{path}: block_tracking: site 'site-a' was founded on block_tracking = "
            f"{founded!r} surveys and this file is {other!r}; a site keeps the tracking "
            "it was founded with (nothing stored)"
        )
        assert len(store.summaries("site-a")) == 2
        assert "\n" not in result.line()
