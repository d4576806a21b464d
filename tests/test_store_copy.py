"""``gprwarn copy-store`` (gprwarn.store.copy) between every pair of backends.

Each test runs on the four directions (SQLite and PostgreSQL, either way,
and each to itself); the source is a store ``gprwarn ingest`` filled, made
once per backend for the module. What a copy must keep is checked against
the source read independently: every record through the store interface
(``_contents``), the file records, and ``history --json`` of every site.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest
from click.testing import CliRunner
from conftest import new_schema_url
from monitor_sites import site_survey
from test_backends_ingest import _contents
from test_ingest import CLOSING
from test_store import _epoch, _site

from gprwarn.cli import main
from gprwarn.store import Store, open_store
from gprwarn.store.copy import StoreCopyError, copy_store
from gprwarn.survey import write_survey

PAIRS = [(a, b) for a in ("sqlite", "postgresql") for b in ("sqlite", "postgresql")]
SITES = ["crit", "quiet", "warn"]


def _run(*args: str):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


@pytest.fixture(scope="module")
def survey_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("sites")
    write_survey(site_survey(site_id="quiet", convergence=[0.0] * 6), root / "q.nc")
    write_survey(site_survey(site_id="warn", convergence=(0, 0, 0.3)), root / "w.nc")
    write_survey(site_survey(site_id="crit", convergence=CLOSING), root / "c.nc")
    return root


@pytest.fixture(scope="module")
def filled(request, survey_dir, tmp_path_factory) -> Callable[[str], str]:
    """The source store of a backend, ingested once for the module (only ever read)."""
    made: dict[str, str] = {}

    def get(backend: str) -> str:
        if backend not in made:
            if backend == "sqlite":
                url = str(tmp_path_factory.mktemp("source") / "source.sqlite")
            else:
                url = new_schema_url(request.getfixturevalue("postgres_database"))
            result = _run("ingest", "--db", url, "--model", "none", str(survey_dir))
            assert result.exit_code == 0, result.output
            made[backend] = url
        return made[backend]

    return get


@pytest.fixture
def empty(request, tmp_path) -> Callable[[str], str]:
    """Makes an empty store of a backend (a file that does not exist yet, or a schema)."""

    def make(backend: str) -> str:
        if backend == "sqlite":
            return str(tmp_path / f"target{len(list(tmp_path.iterdir()))}.sqlite")
        return new_schema_url(request.getfixturevalue("postgres_database"))

    return make


def _files(store: Store) -> list:
    return [f for s in store.site_ids() for f in store.files(s)]


def _histories(url: str) -> dict[str, list]:
    out = {}
    for site_id in SITES:
        result = _run("history", "--db", url, site_id, "--json")
        assert result.exit_code == 0, result.output
        out[site_id] = json.loads(result.stdout)
    return out


def _with_other_sites(url: str) -> None:
    """A site the source does not have, and a 'warn' of other content than the source's."""
    with open_store(url) as store, store.transaction():
        store.put_site(_site("other"))
        store.put_epochs([_epoch("other", t) for t in (1_000, 2_000)])
        store.record_file("h-other", "other.nc", "other", 2)
        store.put_site(_site("warn"))
        store.put_epochs([_epoch("warn")])
        store.record_file("h-warn", "w-elsewhere.nc", "warn", 1)


@pytest.mark.parametrize(("source_kind", "target_kind"), PAIRS)
def test_a_copy_holds_every_record_of_the_source(source_kind, target_kind, filled, empty):
    source, target = filled(source_kind), empty(target_kind)
    with open_store(source, read_only=True) as store:
        expected, files = _contents(store), _files(store)
        n_epochs = sum(len(store.summaries(s)) for s in store.site_ids())
    assert n_epochs == len(CLOSING) + 6 + 3 == 21 and len(files) == 3
    before = _histories(source)
    result = _run("copy-store", source, target)
    assert result.exit_code == 0, result.output
    assert result.stdout.startswith(f"copied 3 sites, {n_epochs} epochs and 3 file records")
    with open_store(target, read_only=True) as store:
        assert _contents(store) == expected
        assert _files(store) == files
    assert _histories(target) == before
    # The copy is a store like any other: ingesting the same files again changes nothing.
    with open_store(source, read_only=True) as store:
        sources = sorted({e.source for s in SITES for e in store.epochs(s)})
    again = _run("ingest", "--db", target, "--model", "none", *sources)
    assert again.exit_code == 0 and "0 stored" in again.stdout and "3 unchanged" in again.stdout


@pytest.mark.parametrize(("source_kind", "target_kind"), PAIRS)
def test_a_target_holding_a_site_is_refused_unless_replace(
    source_kind, target_kind, filled, empty
):
    source, target = filled(source_kind), empty(target_kind)
    _with_other_sites(target)
    with open_store(target, read_only=True) as store:
        held = _contents(store)
    refused = _run("copy-store", source, target)
    assert refused.exit_code == 1
    assert refused.stderr.splitlines() == [
        f"gprwarn copy-store: {target}: already holds 1 of the 3 sites to copy ('warn'); "
        "nothing copied (--replace replaces them)"
    ]
    with open_store(target, read_only=True) as store:
        assert _contents(store) == held
    replaced = _run("copy-store", source, target, "--replace")
    assert replaced.exit_code == 0, replaced.output
    assert replaced.stdout.startswith("copied 3 sites (1 replaced), 21 epochs and 3 file")
    with open_store(source, read_only=True) as src, open_store(target, read_only=True) as dst:
        copied, kept = _by_site(_contents(dst)), _by_site(held)
        # The copied sites are the source's, 'warn' whole; 'other' is kept as it was.
        assert {s: copied[s] for s in SITES} == _by_site(_contents(src))
        assert sorted(copied) == ["crit", "other", "quiet", "warn"]
        assert copied["other"] == kept["other"]
        assert [f for s in SITES for f in dst.files(s)] == _files(src)  # h-warn gone
        assert [f.file_hash for f in dst.files("other")] == ["h-other"]
    assert _histories(target) == _histories(source)


def _by_site(contents: list[tuple]) -> dict[str, list[tuple]]:
    """``_contents`` rows by site: each site's record row (4 values) starts its group."""
    groups: dict[str, list[tuple]] = {}
    site_id = ""
    for row in contents:
        if len(row) == 4:
            site_id = row[0]
        groups.setdefault(site_id, []).append(row)
    return groups


@pytest.mark.parametrize(("source_kind", "target_kind"), PAIRS)
def test_a_copy_that_fails_midway_leaves_the_target_as_it_was(
    source_kind, target_kind, filled, empty, monkeypatch
):
    source, target = filled(source_kind), empty(target_kind)
    _with_other_sites(target)
    with open_store(target, read_only=True) as store:
        held, held_files = _contents(store), _files(store)
    with open_store(source, read_only=True) as src, open_store(target) as dst:
        put = dst.put_epochs
        calls = []

        def fail_on_the_second_site(records, **kw):
            calls.append(records[0].site_id)
            if len(calls) == 2:
                raise OSError("disk full")
            put(records, **kw)

        monkeypatch.setattr(dst, "put_epochs", fail_on_the_second_site)
        with pytest.raises(OSError, match="disk full"):
            copy_store(src, dst, replace=True)
        assert calls == ["crit", "quiet"]  # the first site was written, then the failure
    with open_store(target, read_only=True) as store:
        assert _contents(store) == held and _files(store) == held_files


@pytest.mark.parametrize(("source_kind", "target_kind"), PAIRS)
def test_what_reads_back_wrong_is_not_committed(
    source_kind, target_kind, filled, empty, monkeypatch
):
    # A target that silently loses an epoch of each site: the read-back must see it.
    source, target = filled(source_kind), empty(target_kind)
    with open_store(source, read_only=True) as src, open_store(target) as dst:
        put = dst.put_epochs
        monkeypatch.setattr(dst, "put_epochs", lambda records, **kw: put(records[:-1], **kw))
        with pytest.raises(
            StoreCopyError,
            match=r"'crit' read back wrong after the copy \(11 epochs read back for 12 copied\)",
        ):
            copy_store(src, dst)
    with open_store(target, read_only=True) as store:
        assert store.site_ids() == []


def test_a_target_that_cannot_be_reached_or_is_the_source_is_exit_2(filled, tmp_path):
    source = filled("sqlite")
    unreachable = _run("copy-store", source, "postgresql://postgres:s3cret@127.0.0.1:1/x")
    assert unreachable.exit_code == 2
    (line,) = unreachable.stderr.splitlines()
    assert line.startswith("gprwarn copy-store: postgresql://postgres@127.0.0.1:1/x: cannot")
    assert "s3cret" not in unreachable.output
    same = _run("copy-store", source, f"sqlite://{Path(source).resolve()}")
    assert same.exit_code == 2 and "SOURCE and TARGET are one store" in same.stderr
    missing = _run("copy-store", str(tmp_path / "none.sqlite"), str(tmp_path / "t.sqlite"))
    assert missing.exit_code == 1 and "no such store" in missing.stderr
    assert not (tmp_path / "t.sqlite").exists()
