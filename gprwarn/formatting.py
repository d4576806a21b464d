"""Text shared by the commands, reports and documents: instants and Markdown tables.

Standard library only (``gprwarn status`` formats its times here).
"""

from __future__ import annotations

import calendar
import re
import time
from collections.abc import Iterable, Sequence


def iso_time(time_ns: int) -> str:
    """An instant (ns since 1970, UTC) as ISO 8601 with ``Z``, to the nanosecond it carries."""
    seconds, ns = divmod(int(time_ns), 1_000_000_000)
    stamp = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(seconds))
    return f"{stamp}{f'.{ns:09d}'.rstrip('0') if ns else ''}Z"


_ISO_TIME = re.compile(r"(\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d)(?:\.(\d{1,9}))?Z")


def iso_time_ns(text: str) -> int:
    """The instant (ns since 1970, UTC) that :func:`iso_time` wrote as ``text``: its inverse.

    Raises
    ------
    ValueError
        When ``text`` is not what :func:`iso_time` writes.
    """
    match = _ISO_TIME.fullmatch(text)
    if match is None:
        raise ValueError(f"{text!r} is not an ISO 8601 UTC time such as 2026-01-12T00:00:00Z")
    seconds = calendar.timegm(time.strptime(match.group(1), "%Y-%m-%dT%H:%M:%S"))
    return seconds * 1_000_000_000 + int((match.group(2) or "").ljust(9, "0"))


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    """A Markdown table: ``| a | b |``, a ``|---|---|`` rule, one line per row."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines)
