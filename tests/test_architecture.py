"""The layout docs/ARCHITECTURE.md describes: imports that run one way, light run-time paths.

Imports are read from the source (every ``import``, the ones inside functions
included), so a lazy import cannot hide a cycle or a layer broken upwards.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "gprwarn"

#: Bottom to top; a module may import only from its own layer or below.
#: The first match (longest prefix first) gives a module's layer.
LAYERS: dict[str, int] = {
    # 0: formats and maths
    "gprwarn": 0,
    "gprwarn.exceptions": 0,
    "gprwarn.formatting": 0,
    "gprwarn.feature_names": 0,
    "gprwarn.plainfile": 0,
    "gprwarn.survey": 0,
    "gprwarn.picks": 0,
    "gprwarn.topology": 0,
    "gprwarn.lssvm": 0,
    "gprwarn.cluster": 0,
    # 1: the warning core and the store interface (stdlib only)
    "gprwarn.core": 1,
    "gprwarn.store": 1,
    # 2: computations: the noise band, movement, the learned rule's inputs, predictor and rule
    "gprwarn.noise": 2,
    "gprwarn.movement": 2,
    "gprwarn.learn": 2,
    "gprwarn.learn.inputs": 2,
    "gprwarn.learn.predict": 2,
    "gprwarn.learn.rule": 2,
    # the feature forecaster (lssvm only), which ingest runs after its commit
    "gprwarn.forecast": 2,
    # 3: the site pipeline
    "gprwarn.site": 3,
    # 4: offline work
    "gprwarn.learn.dataset": 4,
    "gprwarn.learn.labels": 4,
    "gprwarn.learn.model": 4,
    "gprwarn.learn.evaluate": 4,
    "gprwarn.report": 4,
    # 5: the command line, which nothing imports
    "gprwarn.cli": 5,
    "gprwarn.__main__": 5,
}


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def imports(path: Path, known: set[str]) -> set[str]:
    """The gprwarn modules ``path`` imports anywhere in its body."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            # "from pkg import sub" imports the submodule
            found.update(f"{node.module}.{a.name}" for a in node.names)
    return {name for name in found if name in known}


def graph() -> dict[str, set[str]]:
    mods = modules()
    known = set(mods)
    return {name: imports(path, known) - {name} for name, path in mods.items()}


def layer(name: str) -> int:
    for prefix in sorted(LAYERS, key=len, reverse=True):
        if name == prefix or name.startswith(prefix + "."):
            return LAYERS[prefix]
    raise AssertionError(f"{name} has no layer in LAYERS: add it (and to ARCHITECTURE.md)")


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``edges`` as a path that ends where it starts, or None."""
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state and (cycle := visit(nxt)) is not None:
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(edges):
        if node not in state and (cycle := visit(node)) is not None:
            return cycle
    return None


def test_the_cycle_finder_finds_a_cycle_and_only_one_that_is_there():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_no_import_cycle_among_gprwarn_modules():
    cycle = find_cycle(graph())
    assert cycle is None, " -> ".join(cycle or [])


def test_every_module_imports_only_from_its_layer_or_below():
    upwards = [
        f"{name} (layer {layer(name)}) imports {dep} (layer {layer(dep)})"
        for name, deps in graph().items()
        for dep in sorted(deps)
        if layer(dep) > layer(name) and not (name == "gprwarn.cli" and dep == "gprwarn")
    ]
    assert not upwards, "\n".join(upwards)


def test_nothing_imports_the_command_line():
    importers = [
        n for n, deps in graph().items() if layer(n) < 5 and any(layer(d) == 5 for d in deps)
    ]
    assert not importers


def _modules_after(code: str, tmp_path: Path) -> set[str]:
    """The modules a fresh interpreter holds after running ``code`` (any exit)."""
    probe = (
        "import atexit, json, sys\n"
        f"atexit.register(lambda: open({str(tmp_path / 'mods.json')!r}, 'w')"
        ".write(json.dumps(sorted(sys.modules))))\n" + code
    )
    subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, capture_output=True, check=False)
    return set(json.loads((tmp_path / "mods.json").read_text()))


def _cli(*args: str) -> str:
    return f"from gprwarn.cli import main\nmain({list(args)!r})\n"


@pytest.fixture(scope="module")
def sample_store(tmp_path_factory) -> Path:
    db = tmp_path_factory.mktemp("store") / "s.sqlite"
    sample = ROOT / "samples" / "quiet20.nc"
    done = subprocess.run(
        [sys.executable, "-m", "gprwarn", "ingest", "--quiet", "--db", str(db), str(sample)],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    return db


#: What ingest must not load. (scikit-learn it may: ripser imports it.)
OFFLINE = (
    "gprwarn.learn.dataset",
    "gprwarn.learn.labels",
    "gprwarn.learn.model",
    "gprwarn.learn.evaluate",
    "gprwarn.report",
    "matplotlib",
)


def test_ingest_loads_no_training_labelling_or_evaluation_module(tmp_path):
    sample = ROOT / "samples" / "blast20.nc"
    loaded = _modules_after(
        _cli("ingest", "--db", str(tmp_path / "s.sqlite"), str(sample)), tmp_path
    )
    assert "gprwarn.site.ingest" in loaded and "gprwarn.learn.rule" in loaded  # it did ingest
    assert not [m for m in OFFLINE if m in loaded]


def test_status_and_history_load_no_numpy(tmp_path, sample_store):
    db = ["--db", str(sample_store)]
    for args in (
        ["status", *db],
        ["history", *db, "sample-quiet20"],
        ["status", "--openmetrics", *db],
        ["export-metrics", *db, str(tmp_path / "gprwarn.prom")],
    ):
        loaded = _modules_after(_cli(*args), tmp_path)
        assert "gprwarn.site.status" in loaded  # it did read the store
        assert "numpy" not in loaded, args
        # the metrics are written by gprwarn itself: the client is for the tests only
        assert not [m for m in loaded if m.startswith("prometheus_client")], args
    assert (tmp_path / "gprwarn.prom").read_text().endswith("# EOF\n")
