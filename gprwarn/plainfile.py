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
    """Write ``document`` as compact JSON, atomically (:func:`write_text_atomically`)."""
    write_text_atomically(path, json.dumps(document, allow_nan=False, separators=(",", ":")))


def write_text_atomically(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` so that no reader ever sees it half-written.

    The text goes to a temporary file in the same directory (so the rename
    stays on one file system), is flushed to the disk (``fsync``), and is
    renamed over ``path``: a reader opens the old file or the new one, and a
    failure at any step (a full disk, a crash before the rename) leaves the old
    file as it was and no temporary file behind. The temporary name is hidden
    and ends in ``.tmp``, so a collector reading ``*.prom`` or ``*.json`` in
    the directory never picks it up. The new file gets the mode a plain
    ``open`` would give (``0o666`` less the umask), not ``mkstemp``'s owner-only
    ``0o600``: a monitoring agent running as another user must be able to read it.
    """
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:  # named for the file asked for, not the temporary one
        raise OSError(exc.errno, exc.strerror, str(path)) from exc
    try:
        with os.fdopen(fd, "wb") as out:
            out.write(text.encode())
            out.flush()
            os.fchmod(out.fileno(), 0o666 & ~_umask())
            os.fsync(out.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        raise
    _fsync_directory(path.parent)


def _umask() -> int:
    # The only portable way to read the umask is to set it; set it straight back.
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _fsync_directory(directory: Path) -> None:
    """Flush the rename itself to the disk, where the system allows it (POSIX does)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems refuse fsync on a directory; the rename is still atomic
    finally:
        os.close(fd)
