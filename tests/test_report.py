"""The report: a page that opens on the level, its charts, table, CSV and barcodes."""

from __future__ import annotations

import html
import itertools
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
from click.testing import CliRunner
from monitor_sites import DAY, START, site_survey

from gprwarn.cli import main
from gprwarn.core import Level, Reference, WarningSettings
from gprwarn.forecast import FeatureForecaster
from gprwarn.report import (
    LEVEL_COLORS,
    ForecastOverlay,
    ReportError,
    age_text,
    choose_epochs,
    make_report,
    plot_h1_count,
    plot_longest_h1,
)
from gprwarn.site.ingest import ingest_file
from gprwarn.store import open_store
from gprwarn.survey import write_survey

CLOSING = (0.0, 0.0, 0.01, 0.02, 0.05, 0.1, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2)
SAMPLES = Path(__file__).resolve().parent.parent / "samples"
FAST = WarningSettings(noise_samples=24)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    path = write_survey(site_survey(convergence=CLOSING), root / "c.nc")
    with open_store(root / "db.sqlite") as s:
        ingest_file(s, path, settings=FAST)
        path.unlink()  # the report must need nothing but the store
        yield s


@pytest.fixture(scope="module")
def blast(tmp_path_factory):
    """The shipped 20-blast sample (21 epochs) in a store, and its report three days on."""
    root = tmp_path_factory.mktemp("blast")
    db = root / "db.sqlite"
    with open_store(db) as s:
        assert ingest_file(s, SAMPLES / "blast20.nc", settings=FAST).status == "stored"
        latest = s.epochs("sample-blast20")[-1].time_ns
        now_s = latest / 1e9 + 3 * 86_400
        index = make_report(s, "sample-blast20", root / "out", now_s=now_s)
    return db, index, now_s


def _cli(*args: str) -> str:
    result = CliRunner().invoke(main, list(args))
    assert result.exit_code in (0, 1, 2), result.output
    return result.stdout


@pytest.fixture
def figures(monkeypatch):
    """The report's figures by file name, kept open for the test instead of closed."""
    import matplotlib.pyplot as plt

    import gprwarn.report as report

    kept = {}

    def keep(fig, path):
        fig.savefig(path, dpi=40)  # the page still finds its files
        kept[path.name] = fig
        return path

    monkeypatch.setattr(report, "_save", keep)
    yield kept
    for fig in kept.values():
        plt.close(fig)


def _site(store, site_id):
    site = store.get_site(site_id)
    return (
        store.epochs(site_id),
        Reference.from_dict(site.reference),
        WarningSettings.from_dict(site.settings),
    )


# ----------------------------------------------------------------- files and page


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
    assert '<a href="history.csv">' in page and (tmp_path / "out" / "history.csv").exists()
    assert "CRITICAL" in page and "site-a" in page


def test_the_page_ignores_the_process_matplotlib_settings(tmp_path, store):
    # A matplotlibrc, or a library imported beside gprwarn (persim 0.3.4 switches
    # text.usetex on at import), must neither restyle the page nor stop it: with
    # usetex every tick label needs LaTeX. Without a LaTeX install this failed.
    plain = make_report(store, "site-a", tmp_path / "plain")
    with matplotlib.rc_context({"text.usetex": True, "lines.linewidth": 9.0}):
        styled = make_report(store, "site-a", tmp_path / "styled")
        assert matplotlib.rcParams["text.usetex"]  # the caller's settings are left as they were
    for name in ("longest_h1.png", "h1_count.png"):
        a = matplotlib.image.imread(plain.parent / name)
        b = matplotlib.image.imread(styled.parent / name)
        assert np.array_equal(a, b)


def test_the_page_opens_on_the_level_the_status_command_gives(blast):
    db, index, now_s = blast
    page = index.read_text()
    status = json.loads(_cli("status", "--db", str(db), "--json", "sample-blast20"))[0]
    level = re.search(r'<span id="level" class="level" style="([^"]+)">(\w+)</span>', page)
    assert level is not None and level.group(2) == status["level"] == "CRITICAL"
    assert LEVEL_COLORS[Level.CRITICAL] in level.group(1)  # in its colour
    # the summary, in the order a reader needs it, before any chart
    order = [
        level.start(),
        page.index(f"latest epoch <b>{status['latest_epoch']}</b> (event 20), 3 days old"),
        page.index(f"drop <b>{status['relative_drop']:.2%}</b>"),
        page.index(
            f"noise band {status['noise_band_low']:.2%} to {status['noise_band_high']:.2%}"
        ),
        page.index("<h2>Why</h2>"),
        page.index('src="longest_h1.png"'),
        page.index('<table class="epochs">'),
        page.index('href="history.csv"'),
        page.index('src="barcode_'),
        page.index("<footer>"),
    ]
    assert order == sorted(order)
    why = re.search(r'<ul class="why">(.*?)</ul>', page).group(1)
    items = re.findall(r"<li>(.*?)</li>", why)
    assert len(items) == len(status["findings"]) >= 2  # one finding a line
    for item, finding in zip(items, status["findings"], strict=True):
        assert f"{finding['rule']}: {html.escape(finding['reason'])}" in item
    footer = re.search(r"<footer>(.*?)</footer>", page).group(1)
    assert "gprwarn 0.1.0" in footer
    stamp = np.datetime_as_string(np.datetime64(int(now_s), "s")) + "Z"
    assert f"generated {stamp}" in footer
    assert "forecast:" not in page  # none is given today


def test_the_epoch_table_and_csv_are_the_history_commands(blast):
    db, index, _ = blast
    page = index.read_text()
    history = json.loads(_cli("history", "--db", str(db), "--json", "sample-blast20"))
    body = re.search(r'<table class="epochs">.*?<tbody>(.*?)</tbody>', page).group(1)
    rows = [
        [re.sub(r"<[^>]+>", "", cell) for cell in re.findall(r"<td>(.*?)</td>", tr)]
        for tr in re.findall(r"<tr[^>]*>(.*?)</tr>", body)
    ]
    expected = [
        [
            h["time"],
            str(h["event"]),
            h["level"],
            f"{h['relative_drop']:.2%}" if h["usable"] else "unknown",
            str(h["h1_count"]),
            f"{h['h1_wasserstein_reference']:.3f} m",
            str(h["n_missing"]),
        ]
        for h in history
    ]
    assert rows == expected and len(rows) == 21
    assert rows[0][5] == "0.000 m"  # the reference epoch is its own reference
    csv_text = (index.parent / "history.csv").read_text()
    assert csv_text == _cli("history", "--db", str(db), "--csv", "sample-blast20")


def test_barcodes_are_the_reference_the_level_changes_and_the_latest(blast):
    db, index, _ = blast
    history = json.loads(_cli("history", "--db", str(db), "--json", "sample-blast20"))
    levels = [h["level"] for h in history]
    wanted = {0, len(levels) - 1} | {
        i for i in range(1, len(levels)) if levels[i] != levels[i - 1]
    }
    stamps = [history[i]["time"].rstrip("Z").replace(":", "") for i in sorted(wanted)]
    shown = re.findall(r'<img src="barcode_([^"]+)\.png"', index.read_text())
    assert shown == stamps and len(shown) < len(levels)  # not every epoch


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


def test_a_bad_epoch_is_a_usage_error_and_leaves_no_directory(blast, tmp_path):
    db, _, _ = blast
    for epoch, code, words in (
        ("garbage", 2, "'garbage' is not an ISO time"),  # usage: exit 2, as documented
        ("2030-01-01T00:00:00Z", 1, "no such epoch of this site in the store"),
    ):
        out = tmp_path / f"page-{code}"
        args = ["report", "--db", str(db), "sample-blast20", "-o", str(out), "--epoch", epoch]
        result = CliRunner().invoke(main, args)
        assert result.exit_code == code and words in result.output, result.output
        assert not out.exists()


def test_strings_from_the_store_are_escaped(tmp_path):
    site_id = "<b>tunnel & 'north' \"2\"</b>"
    path = write_survey(site_survey(site_id=site_id, convergence=[0.0] * 3), tmp_path / "s.nc")
    with open_store(tmp_path / "db.sqlite") as s:
        ingest_file(s, path, settings=WarningSettings(noise_samples=8))
        page = make_report(s, site_id, tmp_path / "out").read_text()
    assert site_id not in page and "<b>tunnel" not in page
    assert page.count(html.escape(site_id)) >= 2  # the title and the heading


def test_age_text():
    assert [age_text(s) for s in (40, 600, 5 * 3600, 3 * 86_400)] == [
        "40 s",
        "10 min",
        "5 h",
        "3 days",
    ]
    assert age_text(-7200).startswith("2 h in the future")


# ----------------------------------------------------------------- charts


def test_level_change_labels_are_inside_the_axes(tmp_path, store, figures):
    records, reference, settings = _site(store, "site-a")
    plot_longest_h1(records, reference, settings, tmp_path / "longest_h1.png")
    fig = figures["longest_h1.png"]
    fig.canvas.draw()
    ax = fig.axes[0]
    box = ax.get_window_extent()
    labels = [t for t in ax.texts if t.get_text().startswith("→ ")]
    levels = [r.level for r in records]
    assert len(labels) == sum(a != b for a, b in itertools.pairwise(levels)) > 0
    for label in labels:
        extent = label.get_window_extent()
        assert box.x0 <= extent.x0 and extent.x1 <= box.x1, label.get_text()
        assert box.y0 <= extent.y0 and extent.y1 <= box.y1, label.get_text()


def test_counts_have_integer_ticks(tmp_path, store, figures):
    records, reference, _ = _site(store, "site-a")
    assert len({r.features["h1_count"] for r in records}) == 1  # a flat count: the hard case
    plot_h1_count(records, reference, tmp_path / "h1_count.png")
    ax = figures["h1_count.png"].axes[0]
    low, high = ax.get_ylim()
    ticks = [t for t in ax.get_yticks() if low <= t <= high]
    assert len(ticks) >= 2 and all(float(t).is_integer() for t in ticks)


def test_a_one_epoch_site_has_its_time_axis_around_its_epoch(tmp_path, figures):
    path = write_survey(site_survey(site_id="one", convergence=[0.0]), tmp_path / "one.nc")
    with open_store(tmp_path / "db.sqlite") as s:
        ingest_file(s, path, settings=WarningSettings(noise_samples=8))
        make_report(s, "one", tmp_path / "out")
    from matplotlib import dates

    epoch = dates.date2num(START)
    for name in ("longest_h1.png", "h1_count.png"):
        low, high = figures[name].axes[0].get_xlim()
        assert low < epoch < high and high - low <= 3, (name, low, high)
        ticks = [t for t in figures[name].axes[0].get_xticks() if low <= t <= high]
        assert len(ticks) >= 2 and all(abs(t - epoch) <= 1.5 for t in ticks)


def test_the_barcode_legend_names_the_tracked_bar(tmp_path, store, figures):
    make_report(store, "site-a", tmp_path / "out", epochs=["2026-01-12T00:00:00Z"])
    record = store.epochs("site-a")[-1]
    fig = figures["barcode_2026-01-12T000000.png"]
    legend = fig.axes[0].get_legend()
    texts = [t.get_text() for t in legend.get_texts()]
    tracked = [t for t in texts if "tracked" in t]
    assert len(tracked) == 1 and "longest H1 bar" in tracked[0]
    # The bar drawn in the tracked colour is the stored longest H1 bar.
    color = next(
        h.get_color() for h, t in zip(legend.legend_handles, texts, strict=True) if "tracked" in t
    )
    bars = [
        line
        for line in fig.axes[1].get_lines()
        if line.get_color() == color and len(line.get_xdata()) == 2
    ]
    assert len(bars) == 1
    start, end = bars[0].get_xdata()
    assert end - start == pytest.approx(record.features["h1_longest_length"], rel=1e-6)


def test_a_forecast_is_drawn_after_the_latest_epoch_with_its_line(tmp_path, blast, figures):
    """The hook for forecasts: the forecaster's own output, on the chart and in the summary."""
    db, _, _ = blast
    with open_store(db, read_only=True) as s:
        records = s.epochs("sample-blast20")
        history = np.array([[r.features["h1_longest_length"]] for r in records])
        model = FeatureForecaster().fit(history)
        value, low, high = model.predict(3, return_interval=True)
        latest = records[-1].time_ns
        times = [latest + k * int(DAY.astype(np.int64)) for k in (1, 2, 3)]
        overlay = ForecastOverlay(times, value[:, 0], low[:, 0], high[:, 0], "OK <never> here")
        page = make_report(s, "sample-blast20", tmp_path / "out", forecast=overlay).read_text()
    assert "forecast: OK &lt;never&gt; here" in page
    ax = figures["longest_h1.png"].axes[0]
    from matplotlib import dates

    drawn = [line for line in ax.get_lines() if line.get_label() == "forecast"]
    assert len(drawn) == 1
    x = np.asarray(drawn[0].get_xdata())
    np.testing.assert_allclose(x[1:], dates.date2num(np.array(times, dtype="datetime64[ns]")))
    np.testing.assert_allclose(np.asarray(drawn[0].get_ydata())[1:], value[:, 0])
    assert ax.get_xlim()[1] > x[-1]  # the axis reaches the forecast
    with pytest.raises(ReportError, match="same length"):
        ForecastOverlay(times, value[:2, 0], low[:, 0], high[:, 0], "")


def test_the_report_command_draws_the_stored_forecast(blast, tmp_path, figures):
    """``gprwarn report`` draws what ``gprwarn forecast --json`` says is stored."""
    db, _, _ = blast
    stored = json.loads(_cli("forecast", "--db", str(db), "--json", "sample-blast20"))
    assert stored["steps"], "the 21-epoch sample has enough epochs for the LS-SVM"
    _cli("report", "--db", str(db), "-o", str(tmp_path / "r"), "sample-blast20")
    page = (tmp_path / "r" / "index.html").read_text()
    assert f"CRITICAL expected in {stored['critical_in']} epochs" in page
    (drawn,) = [
        line
        for line in figures["longest_h1.png"].axes[0].get_lines()
        if line.get_label() == "forecast"
    ]
    expected = [step["features"]["h1_longest_length"]["value"] for step in stored["steps"]]
    np.testing.assert_allclose(np.asarray(drawn.get_ydata())[1:], expected)


# ----------------------------------------------------------------- a real browser

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")

#: Injected into a copy of the page: after every image has loaded or failed, the
#: page's facts go into a <pre id="probe"> that --dump-dom prints.
PROBE = """<script>
window.addEventListener('load', () => {
  const level = document.getElementById('level');
  const box = level.getBoundingClientRect();
  const style = getComputedStyle(level);
  const hit = document.elementFromPoint(box.left + box.width / 2, box.top + box.height / 2);
  const facts = {
    width: document.documentElement.clientWidth,
    height: document.documentElement.scrollHeight,
    images: Array.from(document.images, i => [i.getAttribute('src'), i.complete, i.naturalWidth]),
    level: {text: level.textContent, top: box.top, width: box.width, height: box.height,
            visibility: style.visibility, display: style.display, opacity: style.opacity,
            color: style.color, background: style.backgroundColor,
            uncovered: hit === level || level.contains(hit)},
  };
  const out = document.createElement('pre');
  out.id = 'probe';
  out.textContent = JSON.stringify(facts);
  document.body.appendChild(out);
});
</script>"""


@pytest.fixture(scope="module")
def browser() -> str:
    """A headless browser's path; skipped without one, failed without one under CI=true."""
    found = next((b for b in map(shutil.which, BROWSERS) if b), None)
    if found is None:
        if os.environ.get("CI") == "true":
            pytest.fail(f"no headless browser ({', '.join(BROWSERS)}) under CI=true")
        pytest.skip(f"no headless browser found ({', '.join(BROWSERS)}; apt-get install chromium)")
    return found


def _render(browser: str, page: Path, width: int) -> dict:
    probe = page.with_name("probe.html")  # beside the page: the same relative image paths
    probe.write_text(page.read_text().replace("</body>", PROBE + "</body>"))
    # --no-sandbox: the sandbox refuses to start as root (containers, CI); the page is ours.
    command = [
        browser,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--hide-scrollbars",
        f"--window-size={width},900",
        "--virtual-time-budget=10000",
        "--dump-dom",
        probe.as_uri(),
    ]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120, check=False)
    found = re.search(r'<pre id="probe">(.*?)</pre>', done.stdout, re.S)
    assert found, f"{browser} exited {done.returncode}: {done.stderr[-2000:]}"
    return json.loads(html.unescape(found.group(1)))


def test_the_page_in_a_real_browser(browser, blast):
    _, index, _ = blast
    facts = _render(browser, index, 1280)
    assert facts["width"] == 1280
    assert len(facts["images"]) == len(re.findall(r"<img ", index.read_text())) >= 4
    broken = [src for src, complete, width in facts["images"] if not (complete and width > 0)]
    assert not broken, broken
    level = facts["level"]
    assert level["text"] == "CRITICAL" and level["uncovered"]
    assert 0 <= level["top"] < 200 and level["width"] > 50 and level["height"] > 20
    assert level["visibility"] == "visible" and level["display"] != "none"
    assert float(level["opacity"]) == 1 and level["background"] == "rgb(198, 40, 40)"
    assert level["color"] == "rgb(255, 255, 255)"  # white on red: readable
    assert facts["height"] < 2500, facts["height"]  # a 21-epoch site at 1280 px


def test_a_broken_image_is_caught_by_the_browser_check(browser, blast, tmp_path):
    """The probe is no rubber stamp: a missing picture is reported broken."""
    _, index, _ = blast
    copy = tmp_path / "out"
    shutil.copytree(index.parent, copy)
    (copy / "h1_count.png").unlink()
    facts = _render(browser, copy / "index.html", 1280)
    broken = [src for src, complete, width in facts["images"] if not (complete and width > 0)]
    assert broken == ["h1_count.png"]
