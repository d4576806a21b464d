"""Every error gprwarn raises on purpose, in one place (standard library only).

Each says what a person needs to act: the file, the field and the rule for a
bad file; the store for a store that cannot be used. The command line turns
them into one line and a non-zero exit, never a traceback. Importing this
module costs nothing, so a command can catch any of them without loading the
module that raises it.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any


class PlainFileError(ValueError):
    """A plain-data file (a model file) is unreadable, malformed or tampered with.

    Parameters
    ----------
    file
        The file's path, as given.
    field
        The field that breaks a rule (``"(file)"`` for the file as a whole).
    rule
        What is wrong.
    """

    def __init__(self, file: str, field: str, rule: str):
        self.file, self.field, self.rule = file, field, rule
        super().__init__(f"{file}: {field}: {rule}")


class ModelFileError(PlainFileError):
    """An LS-SVM model file is malformed, tampered with, truncated or of another version."""


class LearnedModelError(PlainFileError):
    """A learned model file is malformed, edited, or made for other inputs."""


class SurveyError(ValueError):
    """A survey file breaks the contract; ``violations`` lists every breach.

    Each violation (:class:`gprwarn.survey.Violation`) reads
    ``file: variable: rule``.
    """

    def __init__(self, violations: Iterable[Any]):
        self.violations: list[Any] = list(violations)
        super().__init__("; ".join(str(v) for v in self.violations))


class PicksError(ValueError):
    """Block picks in CSV break the picks contract; ``problems`` lists every bad cell.

    Each problem (:class:`gprwarn.picks.PickProblem`) reads
    ``file:line: column: rule``.
    """

    def __init__(self, problems: Iterable[Any]):
        self.problems: list[Any] = list(problems)
        super().__init__("; ".join(str(p) for p in self.problems))


class StoreError(RuntimeError):
    """The store cannot be opened or used (wrong schema version, unwritable path...)."""


class StoreConfigError(StoreError):
    """The store named cannot be opened as asked: an unknown URL scheme, a missing driver...

    A usage error (``gprwarn ingest`` exits 2) rather than a store that failed.
    """


class StoreConnectError(StoreConfigError):
    """The store's server cannot be reached or refuses the login.

    A wrong URL, host, port, database, user or password (or a server that is
    down: from here the two look alike). A usage error as its parent is:
    what the command was given cannot reach a store (``gprwarn ingest`` exits
    2), unlike a store that answers but cannot be used (exit 3).
    """


class ReportError(ValueError):
    """The report cannot be made (unknown site, unknown epoch)."""


class LabelError(ValueError):
    """A survey lacks the ground truth the states are defined from."""


class ClusterError(RuntimeError):
    """Work sent to a dask cluster (``--scheduler``) could not be done there."""


class DistributedMissing(ClusterError):
    """A scheduler was asked for but dask.distributed is not installed.

    A usage error (exit 2): the message says what to install.
    """


class SchedulerLost(ClusterError):
    """The dask scheduler could not be reached, or went away while work was on it."""


class TaskLost(ClusterError):
    """A task lost its worker more often than the scheduler allows (``KilledWorker``)."""


class IngestInterrupted(KeyboardInterrupt):
    """An ingest stopped on Ctrl-C (SIGINT): the files it did finish, and those it did not.

    A KeyboardInterrupt, so a caller that does not look for it stops as on any
    Ctrl-C. Every file in ``results`` was handled whole; nothing of a file in
    ``not_ingested`` was stored.
    """

    def __init__(self, results: list[Any], not_ingested: list[str]):
        self.results = results
        self.not_ingested = not_ingested
        super().__init__(f"interrupted: {len(not_ingested)} files not ingested")
