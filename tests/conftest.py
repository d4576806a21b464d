"""Fixtures shared by several test modules."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from threadpoolctl import threadpool_limits


@pytest.fixture(scope="module")
def single_threaded_blas() -> Iterator[None]:
    """The matrices of these tests are tiny: BLAS threads would only fight the machine's other
    jobs. Use with ``pytestmark = pytest.mark.usefixtures("single_threaded_blas")``."""
    with threadpool_limits(limits=1, user_api="blas"):
        yield
