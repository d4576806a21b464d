"""Fixtures shared by several test modules."""

from __future__ import annotations

import itertools
import os
import secrets
import urllib.parse
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

import pytest
from threadpoolctl import threadpool_limits

if TYPE_CHECKING:
    from gprwarn.store import Store


@pytest.fixture(scope="module")
def single_threaded_blas() -> Iterator[None]:
    """The matrices of these tests are tiny: BLAS threads would only fight the machine's other
    jobs. Use with ``pytestmark = pytest.mark.usefixtures("single_threaded_blas")``."""
    with threadpool_limits(limits=1, user_api="blas"):
        yield


# ------------------------------------------------------------------ PostgreSQL

#: The server the PostgreSQL tests use; every project machine and CI runs one here.
DEFAULT_TEST_POSTGRES = "postgresql://postgres@127.0.0.1:5432/postgres"


def postgres_server_url() -> str:
    """The URL of the test server (``$GPRWARN_TEST_POSTGRES``, else the local one)."""
    return os.environ.get("GPRWARN_TEST_POSTGRES") or DEFAULT_TEST_POSTGRES


def _no_server(reason: str) -> NoReturn:
    # A developer without a server skips; CI has one, so there a missing server fails.
    if os.environ.get("CI") == "true":
        pytest.fail(f"CI=true and no PostgreSQL for the tests: {reason}", pytrace=False)
    pytest.skip(f"no PostgreSQL server for the tests ({reason}); set GPRWARN_TEST_POSTGRES")


def _with_dbname(url: str, dbname: str, query: str = "") -> str:
    parts = urllib.parse.urlsplit(url)
    return urllib.parse.urlunsplit((parts.scheme, parts.netloc, f"/{dbname}", query, ""))


@pytest.fixture(scope="module")
def postgres_database() -> Iterator[str]:
    """The URL of a fresh database of its own for the test module, dropped after it."""
    try:
        import psycopg
    except ImportError:
        _no_server("psycopg is not installed: pip install 'gprwarn[test]'")
    admin = postgres_server_url()
    name = f"gprwarn_test_{secrets.token_hex(6)}"
    try:
        with psycopg.connect(admin, autocommit=True, connect_timeout=5) as conn:
            conn.execute(f'CREATE DATABASE "{name}"')
    except psycopg.OperationalError as exc:
        _no_server(" ".join(str(exc).split()))
    try:
        yield _with_dbname(admin, name)
    finally:
        with psycopg.connect(admin, autocommit=True, connect_timeout=5) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def new_schema_url(database_url: str) -> str:
    """A URL to an empty store of its own: a fresh schema in the database at ``database_url``.

    A schema rather than a database per store: creating a database costs far
    more. The URL sets ``search_path`` (libpq's ``options``), so everything the
    store creates and reads is in that schema.
    """
    import psycopg

    schema = f"t_{secrets.token_hex(6)}"
    with psycopg.connect(database_url, autocommit=True) as conn:
        conn.execute(f'CREATE SCHEMA "{schema}"')
    options = urllib.parse.quote(f"-csearch_path={schema}")
    dbname = urllib.parse.urlsplit(database_url).path.lstrip("/")
    return _with_dbname(database_url, dbname, f"options={options}")


@pytest.fixture
def postgres_url(postgres_database: str) -> str:
    """A URL to an empty PostgreSQL store of the test's own (:func:`new_schema_url`)."""
    return new_schema_url(postgres_database)


#: The store backends every store, ingest and command test runs on.
BACKEND_NAMES = ("sqlite", "postgresql")


@pytest.fixture(params=BACKEND_NAMES)
def store_backend(request: pytest.FixtureRequest) -> str:
    """Each store backend in turn."""
    return str(request.param)


@pytest.fixture
def new_store_url(
    request: pytest.FixtureRequest, store_backend: str, tmp_path: Path
) -> Callable[[], str]:
    """Makes what ``--db`` takes for another empty store of this test's backend."""
    counter = itertools.count()

    def make() -> str:
        if store_backend == "sqlite":
            return str(tmp_path / f"store{next(counter)}.sqlite")
        return new_schema_url(request.getfixturevalue("postgres_database"))

    return make


@pytest.fixture
def store_url(new_store_url: Callable[[], str]) -> str:
    """What ``--db`` takes for an empty store of each backend: an SQLite path, a server URL."""
    return new_store_url()


@pytest.fixture
def any_store(store_url: str) -> Iterator[Store]:
    """An empty store, opened for writing, of each backend."""
    from gprwarn.store import open_store

    with open_store(store_url) as store:
        yield store
