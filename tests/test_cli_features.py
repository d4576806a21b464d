"""``gprwarn features``: tables, JSON, region size, missing blocks and bad files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from gprwarn.cli import main
from gprwarn.survey import Opening, Survey, validate_survey, write_survey
from gprwarn.topology import FEATURE_NAMES

DATA = Path(__file__).parent / "data"
RING = DATA / "good" / "ring.nc"  # 42 blocks on a 14 m ring closing 0.2 m an epoch, sigma 2 cm


def run(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(main, ["features", *args])
    return result.exit_code, result.stdout, result.stderr


def test_table_lists_every_feature_of_every_epoch() -> None:
    code, out, _ = run(str(RING))
    assert code == 0
    assert out.count("\nepoch ") == 3
    for name in FEATURE_NAMES:
        assert out.count(f"  {name} ") == 3, name
    assert "region: 42 blocks nearest (0.00, 0.00)" in out


def test_json_matches_the_ring_in_closed_form() -> None:
    code, out, _ = run(str(RING), "--json")
    assert code == 0
    result = json.loads(out)
    assert result["site_id"] == "ring-test" and len(result["region"]["block_ids"]) == 42
    n = 42
    for epoch in result["epochs"]:
        values = epoch["features"]
        assert list(values)[: len(FEATURE_NAMES)] == list(FEATURE_NAMES)
        radius = 14.0 - 0.2 * epoch["epoch"]
        # n evenly spaced points on a circle: one H1 bar from the side to the chord
        # spanning ceil(n/3) steps (here exactly a third: sqrt(3) R). Noise: 2 cm.
        birth = 2 * radius * np.sin(np.pi / n)
        death = 2 * radius * np.sin(np.pi * np.ceil(n / 3) / n)
        assert values["h1_count"] == 1
        assert values["h0_count"] == n and epoch["missing"] == 0
        assert values["h1_longest_birth"] == pytest.approx(birth, abs=0.1)
        assert values["h1_longest_birth"] + values["h1_longest_length"] == pytest.approx(
            death, abs=0.1
        )
    # Thresholds are fixed on the reference epoch and reused for every epoch.
    long_thresholds = {e["features"]["long_threshold"] for e in result["epochs"]}
    assert long_thresholds == {result["thresholds"]["long_threshold"]}


def test_region_k_limits_the_region() -> None:
    code, out, _ = run(str(RING), "--json", "--region-k", "8")
    assert code == 0
    result = json.loads(out)
    assert len(result["region"]["block_ids"]) == 8
    assert all(e["blocks"] == 8 for e in result["epochs"])
    code, _, _ = run(str(RING), "--region-k", "0")
    assert code == 2


def small_survey(tmp_path: Path) -> Path:
    """Six blocks; block 3 goes undetected in epoch 1, leaving an H1-free cloud."""
    positions = np.array(
        [
            [[0, 0], [4, 0], [4, 4], [0, 4], [20, 20], [-20, 20]],
            [[0, 0], [4, 0], [np.nan, np.nan], [0, 4], [20, 20], [-20, 20]],
        ],
        dtype=float,
    )
    survey = Survey(
        site_id="small",
        times=np.array(["2026-01-01T00:00", "2026-01-02T00:00"], dtype="datetime64[ns]"),
        block_ids=np.array([1, 2, 3, 4, 5, 6]),
        positions=positions,
        events=np.array([0, 1]),
        opening=Opening(2.0, 2.0, 1.0, 1.0),
    )
    return write_survey(survey, tmp_path / "small.nc")


def test_missing_blocks_are_reported_and_no_bar_is_null(tmp_path: Path) -> None:
    code, out, _ = run(str(small_survey(tmp_path)), "--json", "--region-k", "4")
    assert code == 0
    result = json.loads(out)
    assert sorted(result["region"]["block_ids"]) == [1, 2, 3, 4]
    first, second = result["epochs"]
    assert (first["blocks"], first["missing"]) == (4, 0)
    assert (second["blocks"], second["missing"]) == (3, 1)
    assert first["features"]["h1_count"] == 1  # the 4 m square
    assert second["features"]["h1_count"] == 0
    assert second["features"]["h1_longest_birth"] is None  # NaN in the library
    code, out, _ = run(str(small_survey(tmp_path)), "--region-k", "4")
    assert code == 0 and "missing 1" in out and "nan" in out


@pytest.mark.parametrize("path", sorted((DATA / "broken").glob("*.nc")), ids=lambda p: p.name)
def test_bad_file_exits_non_zero_with_the_survey_error(path: Path) -> None:
    code, out, err = run(str(path))
    assert code == 1
    assert out == ""
    violations = validate_survey(path)
    assert violations
    for violation in violations:
        assert str(violation) in err


def test_missing_file() -> None:
    code, _, err = run("no/such/survey.nc")
    assert code == 1 and "no/such/survey.nc" in err and "does not exist" in err


def test_region_size_is_the_name_and_region_k_a_hidden_alias() -> None:
    """One concept, one name: ``--region-size``, as ``gprwarn ingest`` calls it."""
    code, out, _ = run(str(RING), "--json", "--region-size", "8")
    assert code == 0
    assert len(json.loads(out)["region"]["block_ids"]) == 8
    _, old, _ = run(str(RING), "--json", "--region-k", "8")
    assert json.loads(old) == json.loads(out)  # scripts using the old name still run
    _, help_text, _ = run("--help")
    assert "--region-size" in help_text and "--region-k" not in help_text
    code, _, _ = run(str(RING), "--region-size", "8", "--region-k", "9")
    assert code == 2
