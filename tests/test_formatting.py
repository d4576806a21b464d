"""Times as text: :func:`gprwarn.formatting.iso_time` and its inverse."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gprwarn.formatting import iso_time, iso_time_ns

#: 1900 to 2200, to the nanosecond.
INSTANTS = st.integers(min_value=-2_208_988_800 * 10**9, max_value=7_258_118_400 * 10**9)


@given(INSTANTS)
def test_iso_time_ns_inverts_iso_time_and_agrees_with_numpy(time_ns):
    text = iso_time(time_ns)
    assert iso_time_ns(text) == time_ns
    assert int(np.datetime64(text.removesuffix("Z"), "ns").astype(np.int64)) == time_ns


@pytest.mark.parametrize(
    "text", ["2026-01-12T00:00:00", "2026-01-12 00:00:00Z", "2026-01-12T00:00:00.1234567890Z", ""]
)
def test_iso_time_ns_refuses_what_iso_time_never_writes(text):
    with pytest.raises(ValueError, match="not an ISO 8601 UTC time"):
        iso_time_ns(text)
