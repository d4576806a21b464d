"""``synth.untracked``: a survey's block identities dropped, its slots shuffled per epoch."""

from __future__ import annotations

import numpy as np
from click.testing import CliRunner
from monitor_sites import site_survey

from gprwarn.survey import read_survey, write_survey
from synth.cli import main
from synth.untracked import without_identities


def _rows(points: np.ndarray) -> list[tuple[float, ...]]:
    """The detected positions of an epoch as a sorted list: a multiset, whatever the slots."""
    return sorted(map(tuple, points[np.isfinite(points).all(axis=1)]))


def test_each_epoch_keeps_its_detected_blocks_in_a_fresh_order(tmp_path):
    tracked = site_survey(convergence=(0.0, 0.1, 0.2), missing=0.1, seed=3)
    untracked = without_identities(tracked, seed=9)
    assert untracked.block_tracking == "none" and tracked.block_tracking == "tracked"
    detected = np.isfinite(tracked.positions).all(axis=2).sum(axis=1)
    assert untracked.n_blocks == detected.max()
    assert untracked.block_ids.tolist() == list(range(untracked.n_blocks))
    for epoch in range(tracked.n_epochs):
        assert _rows(untracked.positions[epoch]) == _rows(tracked.positions[epoch])
        # the detected blocks first, NaN slots after them
        seen = np.isfinite(untracked.positions[epoch]).all(axis=1)
        assert seen[: detected[epoch]].all() and not seen[detected[epoch] :].any()
    # A column is no longer one block: the first slot holds different blocks.
    first = {tuple(untracked.positions[e, 0]) for e in range(untracked.n_epochs)}
    assert len(first) == untracked.n_epochs
    assert np.array_equal(untracked.times, tracked.times)
    assert untracked.truth.keys() == tracked.truth.keys()
    assert untracked.attrs["synth_untracked_seed"] == 9
    back = read_survey(write_survey(untracked, tmp_path / "u.nc"))
    assert back.block_tracking == "none"
    assert np.array_equal(back.positions, untracked.positions, equal_nan=True)


def test_the_shuffles_follow_the_seed():
    tracked = site_survey(convergence=(0.0, 0.0))
    a, b = without_identities(tracked, 1), without_identities(tracked, 1)
    c = without_identities(tracked, 2)
    assert np.array_equal(a.positions, b.positions, equal_nan=True)
    assert not np.array_equal(a.positions, c.positions, equal_nan=True)


def test_blast_untracked_writes_an_untracked_file(tmp_path):
    args = ["blast", "--preset", "coarse", "--blasts", "0", "--epochs", "2", "--seed", "4"]
    tracked, untracked = tmp_path / "t.nc", tmp_path / "u.nc"
    assert CliRunner().invoke(main, [*args, "--out", str(tracked)]).exit_code == 0
    result = CliRunner().invoke(main, [*args, "--untracked", "--out", str(untracked)])
    assert result.exit_code == 0, result.output
    t, u = read_survey(tracked), read_survey(untracked)
    assert t.block_tracking == "tracked" and u.block_tracking == "none"
    for epoch in range(2):  # the same rock and noise, only the slots differ
        assert _rows(u.positions[epoch]) == _rows(t.positions[epoch])
