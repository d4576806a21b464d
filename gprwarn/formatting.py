"""Text shared by the commands, reports and documents: instants and Markdown tables.

Standard library only (``gprwarn status`` formats its times here).
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence


def iso_time(time_ns: int) -> str:
    """An instant (ns since 1970, UTC) as ISO 8601 with ``Z``, to the nanosecond it carries."""
    seconds, ns = divmod(int(time_ns), 1_000_000_000)
    stamp = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(seconds))
    return f"{stamp}{f'.{ns:09d}'.rstrip('0') if ns else ''}Z"


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    """A Markdown table: ``| a | b |``, a ``|---|---|`` rule, one line per row."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines)
