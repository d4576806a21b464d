"""Ingest and the commands on both store backends: the same guarantees on SQLite and PostgreSQL.

Every test here runs once per backend (``store_url`` / ``new_store_url``,
tests/conftest.py), the PostgreSQL one against a real server; the concurrency
tests at the end are PostgreSQL's own (writers of different sites in
parallel). What the stores hold is compared through the store interface
(:func:`_contents`), not the backends' own tables.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner
from monitor_sites import site_survey
from test_ingest import CLOSING, FAST, _levels, _split

from gprwarn.cli import main
from gprwarn.site import ingest as ingest_module
from gprwarn.site.ingest import REJECTED, STORED, UNCHANGED, ingest_file
from gprwarn.store import Store, open_store
from gprwarn.store.postgres import NEEDS_DRIVER
from gprwarn.survey import write_survey


def _run(*args: str):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def _gprwarn(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "gprwarn", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _contents(store: Store) -> list[tuple]:
    """Everything a store holds of its sites and epochs, but the ingest times."""

    def js(value: object) -> str:
        return json.dumps(value, sort_keys=True)  # NaN reads as NaN: equal as text

    out: list[tuple] = []
    for site in store.iter_sites():
        out.append(
            (site.site_id, site.reference_ns, site.region_ids.tobytes(), js(site.reference))
        )
        out.append((js(site.settings),))
        for e in store.epochs(site.site_id):
            out.append(
                (
                    e.site_id,
                    e.time_ns,
                    e.digest,
                    e.source,
                    e.file_hash,
                    e.event,
                    e.sigma,
                    e.region_positions.shape,
                    e.region_positions.tobytes(),
                    e.n_missing,
                    tuple(d.tobytes() for d in e.diagrams),
                    js(e.features),
                    js(e.truth),
                    e.level,
                    js(e.findings),
                    js(e.movement),
                )
            )
    return out


@pytest.fixture
def closing_file(tmp_path):
    return write_survey(site_survey(convergence=CLOSING), tmp_path / "closing.nc")


def test_one_file_is_stored_in_one_transaction_or_not_at_all(store_url, closing_file, monkeypatch):
    def fail(*args: object, **kw: object) -> None:
        raise RuntimeError("the levels could not be computed")

    # A failure after the epochs were written, before the file was recorded.
    with monkeypatch.context() as patch:
        patch.setattr(ingest_module, "reevaluate", fail)
        with open_store(store_url) as store, pytest.raises(RuntimeError, match="levels"):
            ingest_file(store, closing_file, settings=FAST)
    with open_store(store_url) as store:
        assert store.site_ids() == [] and store.summaries("site-a") == []
        result = ingest_file(store, closing_file, settings=FAST)
        assert (result.status, result.stored) == (STORED, len(CLOSING))
        assert len(store.epochs("site-a")) == len(CLOSING)


def test_the_same_file_again_is_unchanged_and_the_same_epochs_are_skipped(
    store_url, closing_file, tmp_path
):
    with open_store(store_url) as store:
        ingest_file(store, closing_file, settings=FAST)
        before = _contents(store)
    with open_store(store_url) as store:
        assert ingest_file(store, closing_file, settings=FAST).status == UNCHANGED
        copy = write_survey(site_survey(convergence=CLOSING), tmp_path / "copy.nc", classic=True)
        other = ingest_file(store, copy, settings=FAST)
        assert (other.status, other.stored, other.skipped) == (STORED, 0, len(CLOSING))
        assert _contents(store) == before


def test_out_of_order_files_give_the_in_order_levels(new_store_url, tmp_path):
    survey = site_survey(convergence=CLOSING)
    whole = write_survey(survey, tmp_path / "whole.nc")
    parts = _split(survey, [slice(0, 4), slice(8, 12), slice(4, 8)])
    files = [write_survey(p, tmp_path / f"part{i}.nc") for i, p in enumerate(parts)]
    with open_store(new_store_url()) as a, open_store(new_store_url()) as b:
        ingest_file(a, whole, settings=FAST)
        for f in files:
            assert ingest_file(b, f, settings=FAST).status == STORED
        assert [s.time_ns for s in b.summaries("site-a")] == [
            s.time_ns for s in a.summaries("site-a")
        ]
        assert _levels(a) == _levels(b)
        assert [s.findings for s in a.summaries("site-a")] == [
            s.findings for s in b.summaries("site-a")
        ]


def test_a_conflicting_epoch_is_refused_unless_replace(store_url, closing_file, tmp_path):
    with open_store(store_url) as store:
        ingest_file(store, closing_file, settings=FAST)
        before = _contents(store)
        changed = site_survey(convergence=CLOSING, seed=99)  # same epochs, other noise
        path = write_survey(changed, tmp_path / "changed.nc")
        refused = ingest_file(store, path, settings=FAST)
        assert refused.status == REJECTED and "--replace" in refused.message
        assert _contents(store) == before
        replaced = ingest_file(store, path, replace=True, settings=FAST)
        assert (replaced.status, replaced.replaced) == (STORED, len(CLOSING))
        assert [e.digest for e in store.epochs("site-a")] == [
            changed.epoch_digest(i) for i in range(len(CLOSING))
        ]
        # The old file no longer describes the store, so it is not skipped as unchanged.
        assert ingest_file(store, closing_file, settings=FAST).status == REJECTED


@pytest.fixture
def three_sites(tmp_path):
    """Quiet (OK), one step of closing (WARNING), closing on (CRITICAL), rules alone."""
    root = tmp_path / "sites"
    root.mkdir()
    write_survey(site_survey(site_id="quiet", convergence=[0.0] * 6), root / "q.nc")
    write_survey(site_survey(site_id="warn", convergence=(0, 0, 0.3)), root / "w.nc")
    write_survey(site_survey(site_id="crit", convergence=CLOSING), root / "c.nc")
    return root


def test_ingest_status_history_and_forget_through_the_command_line(store_url, three_sites):
    ingested = _run("ingest", "--db", store_url, "--model", "none", str(three_sites))
    assert ingested.exit_code == 0, ingested.output
    for args, code in [(["quiet"], 0), (["warn"], 1), (["crit"], 2), ([], 2), (["nowhere"], 3)]:
        result = _run("status", "--db", store_url, *args)
        assert result.exit_code == code, (args, result.output)
    lines = _run("status", "--db", store_url).stdout.splitlines()
    assert [line.split()[:2] for line in lines] == [
        ["CRITICAL", "crit:"],
        ["WARNING", "warn:"],
        ["OK", "quiet:"],
    ]
    history = json.loads(_run("history", "--db", store_url, "crit", "--json").stdout)
    with open_store(store_url, read_only=True) as store:
        levels = [s.level for s in store.summaries("crit")]
    assert len(history) == len(CLOSING)
    assert [r["level"] for r in history] == [
        ["OK", "WARNING", "CRITICAL", "UNKNOWN"][x] for x in levels
    ]
    forgot = _run("forget", "--db", store_url, "--yes", "warn", "quiet")
    assert forgot.exit_code == 0 and "forgot site warn: 3 epochs removed" in forgot.stdout
    with open_store(store_url, read_only=True) as store:
        assert store.site_ids() == ["crit"]
    # Their files are no longer known: ingesting again stores them again.
    again = _run("ingest", "--db", store_url, "--model", "none", str(three_sites))
    assert again.exit_code == 0 and "2 stored (9 new epochs)" in again.output, again.output


def test_both_backends_hold_the_same_after_the_same_ingest(tmp_path, postgres_url, three_sites):
    lite = str(tmp_path / "s.sqlite")
    for db in (lite, postgres_url):
        assert _run("ingest", "--db", db, "--model", "none", str(three_sites)).exit_code == 0
    with open_store(lite) as a, open_store(postgres_url) as b:
        assert _contents(a) == _contents(b) != []
    # Status as the commands show it (its age, read off the clock, aside).
    a, b = (json.loads(_run("status", "--db", db, "--json").stdout) for db in (lite, postgres_url))
    assert [(r["site_id"], r["level"], r["reason"]) for r in a] == [
        (r["site_id"], r["level"], r["reason"]) for r in b
    ]


_WITHOUT_PSYCOPG = (
    "import sys; sys.modules['psycopg'] = None; from gprwarn.cli import main; main()"
)


def test_a_server_url_without_psycopg_is_one_line_exit_2_or_unknown(tmp_path, closing_file):
    url = "postgresql://nobody@127.0.0.1:1/none"

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-c", _WITHOUT_PSYCOPG, *args], capture_output=True, text=True
        )

    ingest = run("ingest", "--db", url, str(closing_file))
    assert ingest.returncode == 2, ingest.stderr
    assert ingest.stderr.splitlines()[0] == f"gprwarn ingest: {NEEDS_DRIVER}"
    assert "Traceback" not in ingest.stderr
    status = run("status", "--db", url)
    assert status.returncode == 3
    assert status.stdout.strip() == f"UNKNOWN: gprwarn status: {NEEDS_DRIVER}"
    unknown = run("ingest", "--db", "mysql://u@h/d", str(closing_file))
    assert unknown.returncode == 2 and "unknown store URL scheme 'mysql'" in unknown.stderr


# ---------------------------------------------------------------- PostgreSQL, concurrent


def test_four_processes_on_four_sites_at_once_all_store_every_epoch_once(postgres_url, tmp_path):
    files = [
        write_survey(
            site_survey(site_id=f"p{i}", convergence=CLOSING[:6], seed=i), tmp_path / f"{i}.nc"
        )
        for i in range(4)
    ]
    procs = [_gprwarn("ingest", "--db", postgres_url, "--model", "none", str(f)) for f in files]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err
    with open_store(postgres_url, read_only=True) as store:
        assert store.site_ids() == ["p0", "p1", "p2", "p3"]
        stored = [(s.site_id, s.time_ns) for i in range(4) for s in store.summaries(f"p{i}")]
        assert len(stored) == len(set(stored)) == 4 * 6
        assert all(store.file_known(_sha256(f)) for f in files)


def test_two_processes_on_one_site_serialise_without_duplicate_or_error(postgres_url, tmp_path):
    shared = write_survey(site_survey(site_id="shared", convergence=CLOSING), tmp_path / "s.nc")
    copies = [shutil.copy(shared, tmp_path / f"copy{i}.nc") for i in range(2)]
    halves = _split(site_survey(site_id="shared", convergence=CLOSING), [slice(0, 12, 2)])
    half = write_survey(halves[0], tmp_path / "half.nc", classic=True)  # other bytes
    procs = [
        _gprwarn("ingest", "--db", postgres_url, "--model", "none", str(copies[0]), str(half)),
        _gprwarn("ingest", "--db", postgres_url, "--model", "none", str(half), str(copies[1])),
    ]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err
    with open_store(postgres_url, read_only=True) as store:
        assert store.site_ids() == ["shared"]
        times = [s.time_ns for s in store.summaries("shared")]
        assert len(times) == len(set(times)) == len(CLOSING)
        # Each epoch stored once, from one of the files, whichever came first.
        assert {e.digest for e in store.epochs("shared")} == {
            site_survey(site_id="shared", convergence=CLOSING).epoch_digest(i)
            for i in range(len(CLOSING))
        }


def _sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def test_status_and_history_load_no_numpy_on_either_backend(store_url, three_sites, tmp_path):
    # status runs from cron on every check: numpy's import is most of its start-up.
    assert _run("ingest", "--db", store_url, "--model", "none", str(three_sites)).exit_code == 0
    mods = str(tmp_path / "mods.json")
    for command in (["status"], ["history", "crit", "--json"]):
        probe = (
            "import json, sys\n"
            "from gprwarn.cli import main\n"
            "try:\n"
            f"    main({[*command, '--db', store_url]!r})\n"
            "except SystemExit as exc:\n"
            "    code = exc.code\n"
            f"open({mods!r}, 'w').write(json.dumps([code, sorted(sys.modules)]))\n"
        )
        subprocess.run([sys.executable, "-c", probe], capture_output=True, check=True)
        code, loaded = json.loads(Path(mods).read_text())
        assert code in (0, 2), command  # it worked: CRITICAL is the worst site's level
        assert "numpy" not in loaded, command
