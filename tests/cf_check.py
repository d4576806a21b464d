"""What the IOOS compliance checker (``compliance-checker --test=cf:1.8``) finds in a file.

The checker is the tool a netCDF user runs on a file before trusting it, so
the tests ask it rather than re-implementing CF rules. It is in the ``test``
extra; without it the tests that need it are skipped with the reason (under
``CI=true`` they fail: CI installs the extra).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

#: The medium findings docs/SURVEY_FORMAT.md documents ("CF conventions"): the
#: checker, finding no latitude/longitude, takes a variable of the epochs alone
#: (ground truth of the whole opening) for a point feature.
DOCUMENTED_MEDIUM = (re.compile(r"truth_\w+ is not a timeseries, it is detected as a point"),)


def cf_findings(path: str | Path) -> dict[str, list[str]]:
    """The checker's failed messages by priority: ``"high"``, ``"medium"``, ``"low"``."""
    try:
        from compliance_checker.cf.cf_1_8 import CF1_8Check
        from compliance_checker.suite import CheckSuite
    except ImportError:
        reason = "compliance-checker is not installed (pip install -e '.[test]')"
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI=true and {reason}", pytrace=False)
        pytest.skip(reason)
    suite = CheckSuite()
    # Only the CF checker: loading all of them imports the deprecated IOOS SOS ones.
    suite.checkers = {"cf:1.8": CF1_8Check}
    dataset = suite.load_dataset(str(path))
    try:
        results, errors = suite.run_all(dataset, ["cf:1.8"], skip_checks=[])["cf:1.8"]
    finally:
        dataset.close()
    assert not errors, errors  # a check that crashed is no pass
    found: dict[str, list[str]] = {"high": [], "medium": [], "low": []}
    names = {3: "high", 2: "medium", 1: "low"}
    for result in results:
        if result.value[0] != result.value[1]:
            found[names[result.weight]] += [f"{result.name}: {m}" for m in result.msgs]
    return found


def undocumented(findings: dict[str, list[str]]) -> list[str]:
    """The high findings and the medium ones docs/SURVEY_FORMAT.md does not list."""
    medium = [m for m in findings["medium"] if not any(d.search(m) for d in DOCUMENTED_MEDIUM)]
    return findings["high"] + medium
