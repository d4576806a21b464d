"""Plain data: the JSON reader and writer of model files, and strict-JSON values.

Model files are JSON (never pickle). The LS-SVM files (:mod:`gprwarn.lssvm.io`)
and the learned-warning files (:mod:`gprwarn.learn.predict`) read them the same
way; this module imports the standard library only, so the learned rule's load
path stays light.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gprwarn.exceptions import PlainFileError


def read_json_object(
    path: str | os.PathLike[str], error: type[PlainFileError] = PlainFileError
) -> dict[str, Any]:
    """The one JSON object a file holds, or ``error`` naming why it cannot be read."""
    file = str(path)
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise error(file, "(file)", f"cannot be read: {exc.strerror}") from None
    try:
        document = json.loads(text)
    except json.JSONDecodeError as exc:
        rule = f"is not valid JSON (truncated or corrupted?): {exc}"
        raise error(file, "(file)", rule) from None
    if not isinstance(document, dict):
        raise error(file, "(file)", "must hold one JSON object")
    return document


def jsonable(value: Any) -> Any:
    """``value`` with every non-finite float as None, lists for tuples: strict JSON has no NaN.

    A feature of no bar is NaN, an immortal bar's death is inf; both are "no
    number" to a JSON reader.
    """
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def checksum(document: dict[str, Any], keys: Sequence[str] | None = None) -> str:
    """``sha256:<hex>`` of the canonical JSON of ``document`` (its ``keys``, else all but
    ``checksum``): sorted keys, no spaces, no NaN, so any edit of a value changes it.

    Raises
    ------
    ValueError
        When a value is not finite (strict JSON has no NaN).
    """
    names = [k for k in document if k != "checksum"] if keys is None else keys
    body = {k: document[k] for k in names}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return "sha256:" + hashlib.sha256(text.encode()).hexdigest()


def write_json_object(path: str | os.PathLike[str], document: dict[str, Any]) -> None:
    """Write ``document`` as compact JSON, atomically: the file at ``path`` is replaced
    only once the new one is completely written, never left half-written.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
    try:
        with os.fdopen(fd, "w") as out:
            json.dump(document, out, allow_nan=False, separators=(",", ":"))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
