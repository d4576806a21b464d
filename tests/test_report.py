"""The report: PNG pictures and an index.html that shows them, from the store alone."""

from __future__ import annotations

import re

import matplotlib.image
import numpy as np
import pytest
from monitor_sites import site_survey

from gprwarn.core import WarningSettings
from gprwarn.report import ReportError, choose_epochs, make_report
from gprwarn.site.ingest import ingest_file
from gprwarn.store import open_store
from gprwarn.survey import write_survey

CLOSING = (0.0, 0.0, 0.01, 0.02, 0.05, 0.1, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    path = write_survey(site_survey(convergence=CLOSING), root / "c.nc")
    with open_store(root / "db.sqlite") as s:
        ingest_file(s, path, settings=WarningSettings(noise_samples=24))
        path.unlink()  # the report must need nothing but the store
        yield s


def test_report_writes_pictures_the_index_shows(tmp_path, store):
    index = make_report(store, "site-a", tmp_path / "out")
    page = index.read_text()
    shown = re.findall(r'<img src="([^"]+)"', page)
    written = sorted(p.name for p in (tmp_path / "out").glob("*.png"))
    assert sorted(shown) == written
    assert {"longest_h1.png", "h1_count.png"} <= set(written)
    for name in written:
        image = matplotlib.image.imread(tmp_path / "out" / name)
        assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 400
        assert np.ptp(image[..., :3]) > 0.5  # something is drawn, not a blank canvas
    assert "CRITICAL" in page and "site-a" in page


def test_chosen_barcodes_are_reference_level_changes_and_latest(store):
    records = store.epochs("site-a")
    site = store.get_site("site-a")
    levels = [r.level for r in records]
    changes = [i for i in range(1, len(levels)) if levels[i] != levels[i - 1]]
    assert changes  # the sequence does change level
    assert choose_epochs(records, site.reference_ns) == sorted({0, *changes, len(records) - 1})
    assert len(choose_epochs(records * 3, site.reference_ns, limit=4)) <= 4


def test_requested_epochs_and_errors(tmp_path, store):
    index = make_report(store, "site-a", tmp_path / "o", epochs=["2026-01-03T00:00:00Z"])
    barcodes = sorted(p.name for p in index.parent.glob("barcode_*.png"))
    assert barcodes == ["barcode_2026-01-03T000000.png"]
    with pytest.raises(ReportError, match="no such epoch"):
        make_report(store, "site-a", tmp_path / "o", epochs=["2030-01-01T00:00:00"])
    with pytest.raises(ReportError, match="not an ISO time"):
        make_report(store, "site-a", tmp_path / "o", epochs=["yesterday"])
    with pytest.raises(ReportError, match="not in the store"):
        make_report(store, "nowhere", tmp_path / "o")
