"""The layer rule of docs/architecture.md: each `gcs` sub-package imports only from the layers
below it (or its own), no two modules import each other (directly or round a cycle), and only
`gcs.cli` imports the simulator. Every import counts: module level, inside functions, and
under TYPE_CHECKING."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from tests.conftest import ROOT

LAYERS = (
    "core",
    "planning",
    "mavlink",
    "planfile",
    "link",
    "flight",
    "station",
    "bus",
    "web",
    "server",
    "cli",
)


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def imports_of(path: Path) -> set[str]:
    """Every module `path` imports (absolute names; `from a import b` gives `a.b` where `a.b`
    is a module, else `a`)."""
    tree = ast.parse(path.read_text(), str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                raise AssertionError(f"{path}: relative import; write it absolute")
            base = node.module or ""
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.add(sub if _is_module(sub) else base)
    return found


def _is_module(name: str) -> bool:
    p = ROOT.joinpath(*name.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def layer_of(module: str) -> int | None:
    """The layer index of a `gcs.<layer>...` module; None for `gcs` itself."""
    parts = module.split(".")
    if parts[0] != "gcs" or len(parts) == 1:
        return None
    return LAYERS.index(parts[1])


def violations(graph: dict[str, set[str]]) -> list[str]:
    """Upward imports, simulator imports outside `gcs.cli`, and import cycles among `gcs`
    modules, each as one line."""
    out = []
    for src, targets in sorted(graph.items()):
        here = layer_of(src)
        for dst in sorted(targets):
            if dst.split(".")[0] == "sitl_harness" and not src.startswith("gcs.cli"):
                out.append(f"{src} imports the simulator {dst}: only gcs.cli may")
            if not dst.startswith("gcs."):
                continue
            there = layer_of(dst)
            if here is not None and there is not None and there > here:
                out.append(
                    f"{src} (layer {LAYERS[here]}) imports {dst} (layer {LAYERS[there]}, above it)"
                )
    out.extend(f"import cycle: {' -> '.join(c)}" for c in _cycles(graph))
    return out


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle through each strongly connected group of modules (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    groups: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append([*sorted(group), min(group)])

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return groups


def gcs_graph() -> dict[str, set[str]]:
    graph = {}
    for path in sorted((ROOT / "gcs").rglob("*.py")):
        graph[module_name(path)] = {
            m for m in imports_of(path) if m.split(".")[0] in ("gcs", "sitl_harness")
        }
    return graph


def test_every_module_is_in_a_layer() -> None:
    loose = [p.name for p in (ROOT / "gcs").glob("*.py") if p.name != "__init__.py"]
    assert loose == [], f"modules outside the layers: {loose}; put each in one of {LAYERS}"
    packages = sorted(p.name for p in (ROOT / "gcs").iterdir() if (p / "__init__.py").is_file())
    assert packages == sorted(LAYERS)


def test_gcs_imports_only_downward_without_cycles() -> None:
    graph = gcs_graph()
    assert len(graph) > 40
    assert violations(graph) == []


def test_the_simulator_imports_no_more_of_gcs_than_its_core() -> None:
    for path in sorted((ROOT / "sitl_harness").rglob("*.py")):
        for m in imports_of(path):
            if m.startswith("gcs"):
                assert m.startswith("gcs.core."), f"{module_name(path)} imports {m}"


@pytest.mark.parametrize(
    ("graph", "expected"),
    [
        (
            {"gcs.core.geo": {"gcs.flight.fly"}, "gcs.flight.fly": set()},
            "gcs.core.geo (layer core) imports gcs.flight.fly (layer flight, above it)",
        ),
        (
            {"gcs.flight.fly": {"sitl_harness.sim"}},
            "gcs.flight.fly imports the simulator sitl_harness.sim: only gcs.cli may",
        ),
        (
            {"gcs.planning.a": {"gcs.planning.b"}, "gcs.planning.b": {"gcs.planning.a"}},
            "import cycle: gcs.planning.a -> gcs.planning.b -> gcs.planning.a",
        ),
    ],
)
def test_the_rule_finds_what_it_should(graph: dict[str, set[str]], expected: str) -> None:
    assert violations(graph) == [expected]
    assert violations({"gcs.cli.demo": {"sitl_harness.process", "gcs.core.aio"}}) == []
