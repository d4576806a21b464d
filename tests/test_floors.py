"""The dependency floors in pyproject.toml are true: the suite passes on them.

The slow test installs the project into a fresh virtual environment of the
oldest Python that ``requires-python`` admits, every dependency pinned to its
``>=`` floor through ``pip install --constraint``, and runs the default suite
there. The fast tests keep that possible (every dependency has a floor) and
keep the version written in one place.
"""

from __future__ import annotations

import glob
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from click.testing import CliRunner
from packaging.version import Version  # pytest's own dependency

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: pytest itself depends on tomli there
    import tomli as tomllib

import gprwarn

ROOT = Path(__file__).resolve().parent.parent

#: ``name>=floor`` and nothing else: an upper bound or a marker would need more than a floor.
FLOOR = re.compile(r"([A-Za-z0-9][A-Za-z0-9._-]*)\s*>=\s*([0-9][0-9A-Za-z.]*)")


def project() -> dict:
    with open(ROOT / "pyproject.toml", "rb") as f:
        return tomllib.load(f)["project"]


def requirements() -> list[str]:
    """The runtime dependencies and the ``test`` extra: what the suite runs on."""
    meta = project()
    return [*meta["dependencies"], *meta["optional-dependencies"]["test"]]


def floors() -> dict[str, str]:
    out: dict[str, str] = {}
    for req in requirements():
        match = FLOOR.fullmatch(req.strip())
        assert match, f"{req!r} is not of the form name>=floor"
        name = match[1].lower().replace("_", "-")
        assert name not in out, f"{name} is required twice"
        out[name] = match[2]
    return out


def test_every_dependency_has_a_floor() -> None:
    found = floors()
    assert len(found) == len(requirements())
    assert {"numpy", "scikit-learn", "click", "pytest"} <= found.keys()


def test_the_version_is_written_once() -> None:
    meta = project()
    assert "version" not in meta and "version" in meta["dynamic"]
    with open(ROOT / "pyproject.toml", "rb") as f:
        dynamic = tomllib.load(f)["tool"]["setuptools"]["dynamic"]
    assert dynamic["version"] == {"attr": "gprwarn.__version__"}
    assert re.fullmatch(r"\d+\.\d+\.\d+", gprwarn.__version__)


@pytest.mark.parametrize("cli", ["gprwarn.cli", "synth.cli"])
def test_version_option_prints_the_package_version(cli: str) -> None:
    main = __import__(cli, fromlist=["main"]).main
    result = CliRunner().invoke(main, ["--version"])
    assert result.exit_code == 0, result.output
    assert result.stdout == f"{cli.split('.')[0]}, version {gprwarn.__version__}\n"


def oldest_python() -> Path | None:
    """An interpreter of the lowest minor version ``requires-python`` admits, if one is here."""
    spec = project()["requires-python"]
    match = re.fullmatch(r">=\s*3\.(\d+)", spec.strip())
    assert match, f"requires-python {spec!r}: expected >=3.N"
    minor = int(match[1])
    candidates = [os.environ.get("GPRWARN_FLOOR_PYTHON"), shutil.which(f"python3.{minor}")]
    pyenv = Path(os.environ.get("PYENV_ROOT", Path.home() / ".pyenv"))
    candidates += sorted(glob.glob(str(pyenv / "versions" / f"3.{minor}.*" / "bin" / "python")))
    for candidate in candidates:
        if not candidate:
            continue
        probe = subprocess.run(
            [candidate, "-c", "import sys; print(*sys.version_info[:2])"],
            capture_output=True,
            text=True,
        )
        if probe.returncode == 0 and probe.stdout.split() == ["3", str(minor)]:
            return Path(candidate)
    return None


def _tail(proc: subprocess.CompletedProcess, lines: int = 40) -> str:
    return "\n".join((proc.stdout + proc.stderr).splitlines()[-lines:])


@pytest.mark.slow
def test_the_suite_passes_on_the_floors(tmp_path: Path) -> None:
    python = oldest_python()
    if python is None:
        pytest.skip(
            f"no Python of the oldest version requires-python admits "
            f"({project()['requires-python']}) on PATH or in pyenv; set GPRWARN_FLOOR_PYTHON"
        )
    pins = floors()
    constraints = tmp_path / "floors.txt"
    constraints.write_text("".join(f"{name}=={v}\n" for name, v in sorted(pins.items())))
    venv = tmp_path / "venv"
    subprocess.run([python, "-m", "venv", venv], check=True)
    py = venv / "bin" / "python"
    # The tree under test, not whatever PYTHONPATH points the calling interpreter at.
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    install = subprocess.run(
        [py, "-m", "pip", "install", "-q", "--constraint", constraints, "-e", f"{ROOT}[test]"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert install.returncode == 0, f"installing the floors failed:\n{_tail(install)}"
    # --constraint only caps what pip picks; check it picked the floors themselves.
    versions = "import importlib.metadata as m, sys; print(*map(m.version, sys.argv[1:]))"
    report = subprocess.run(
        [py, "-c", versions, *pins], capture_output=True, text=True, check=True, env=env
    )
    installed = dict(zip(pins, report.stdout.split(), strict=True))
    wrong = {n: v for n, v in installed.items() if Version(v) != Version(pins[n])}
    assert not wrong, f"installed above the floor: {wrong}"
    suite = subprocess.run(
        [py, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", "-m", "not slow"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
    )
    assert suite.returncode == 0, f"the suite fails on the floors:\n{_tail(suite)}"
    lint = subprocess.run(
        [py, "-m", "ruff", "check", "."], cwd=ROOT, capture_output=True, text=True, env=env
    )
    assert lint.returncode == 0, f"ruff check fails on its floor:\n{_tail(lint)}"
