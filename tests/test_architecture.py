"""The house rules, checked on the source: the layers of gimbalctl (no import cycle, no upward import), sim
never importing gimbalctl, module sizes, short module docstrings, and docs/architecture.md showing the real
import graph (regenerate it with ``python tests/test_architecture.py``)."""

from __future__ import annotations

import ast
import fnmatch
import functools
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PKG = REPO / "gimbalctl"

#: Bottom to top. A module may import only modules of lower layers (imports under ``if TYPE_CHECKING:``
#: are for type checkers, not edges). Patterns are fnmatch patterns on module names.
LAYERS: list[tuple[str, list[str]]] = [
    ("leaves", ["gimbalctl.errors", "gimbalctl.units", "gimbalctl.clock", "gimbalctl.rotation",
                "gimbalctl.controltable", "gimbalctl._version", "gimbalctl.textfiles", "gimbalctl.quat"]),
    ("models", ["gimbalctl.models"]),
    ("lock policies", ["gimbalctl.lock"]),
    ("kinematics: path solver", ["gimbalctl.ikpath"]),
    ("config, kinematics", ["gimbalctl.config", "gimbalctl.kinematics"]),
    ("planning: types", ["gimbalctl.planning.types"]),
    ("planning: paths, timing, output", ["gimbalctl.planning.paths", "gimbalctl.planning.timing",
                                        "gimbalctl.planning.output"]),
    ("planning: refinement, smooth timing", ["gimbalctl.planning.refine", "gimbalctl.planning.smooth"]),
    ("planning: joint path", ["gimbalctl.planning.jointpath"]),
    ("planning: planner", ["gimbalctl.planning.planner"]),
    ("planning", ["gimbalctl.planning"]),
    ("files, ports", ["gimbalctl.trajfile", "gimbalctl.ports", "gimbalctl.shipped"]),
    ("provisioning, discovery", ["gimbalctl.provisioning", "gimbalctl.discovery"]),
    ("bus", ["gimbalctl.bus"]),
    ("governor, records, interrupts", ["gimbalctl.governor", "gimbalctl.records", "gimbalctl.interrupts",
                                        "gimbalctl.basemotion"]),
    ("playback", ["gimbalctl.playback"]),
    ("live", ["gimbalctl.live"]),
    ("controller", ["gimbalctl.controller"]),
    ("reports", ["gimbalctl.reports"]),
    # the integrations: each its own package, none imports another (they meet in the CLI)
    ("integrations", ["gimbalctl.mavlink", "gimbalctl.mavlink.*", "gimbalctl.bridge", "gimbalctl.bridge.*",
                      "gimbalctl.view", "gimbalctl.view.*"]),
    ("cli: common", ["gimbalctl.cli.common"]),
    ("cli: commands", ["gimbalctl.cli.*"]),
    ("cli", ["gimbalctl.cli"]),
    ("entry points", ["gimbalctl.__main__", "gimbalctl"]),
]
MAX_LINES = 700
MAX_DOCSTRING_LINES = 16


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def runtime_imports(path: Path) -> set[str]:
    """gimbalctl/sim modules imported by ``path`` at run time (function-level imports included)."""
    tree = ast.parse(path.read_text())
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(n) for n in ast.walk(node))
    out: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                # "from gimbalctl.planning import timing": the submodule, not the package
                out.add(sub if (REPO / Path(*sub.split("."))).with_suffix(".py").exists()
                        or (REPO / Path(*sub.split(".")) / "__init__.py").exists() else node.module)
    return {m for m in out if m.split(".")[0] in ("gimbalctl", "sim")}


@functools.lru_cache(maxsize=1)
def _graph() -> tuple[tuple[str, frozenset[str]], ...]:
    return tuple((module_name(p), frozenset(runtime_imports(p))) for p in sorted(PKG.rglob("*.py")))


def graph() -> dict[str, set[str]]:
    return {m: set(d) for m, d in _graph()}


def layer_of(mod: str) -> int:
    for i, (_, pats) in enumerate(LAYERS):
        if mod in pats:
            return i
    for i, (_, pats) in enumerate(LAYERS):
        if any(fnmatch.fnmatch(mod, p) for p in pats):
            return i
    raise AssertionError(f"module {mod} is in no layer of tests/test_architecture.py: add it")


def test_every_import_points_down_the_layers():
    bad = []
    for mod, deps in graph().items():
        for dep in deps:
            if dep.split(".")[0] == "sim":
                if mod != "gimbalctl.ports":
                    bad.append(f"{mod} -> {dep} (only gimbalctl.ports may import sim)")
                continue
            if LAYERS[layer_of(mod)][0] == "integrations" and dep.split(".")[:2] == mod.split(".")[:2]:
                continue                      # inside one integration package (gimbalctl.mavlink.*)
            if layer_of(dep) >= layer_of(mod):
                bad.append(f"{mod} (layer {LAYERS[layer_of(mod)][0]!r}) -> {dep} "
                           f"(layer {LAYERS[layer_of(dep)][0]!r})")
    assert not bad, "upward or sideways imports:\n" + "\n".join(sorted(bad))


def test_the_graph_has_no_cycle():
    g = {m: {d for d in deps if d.startswith("gimbalctl")} for m, deps in graph().items()}
    state: dict[str, int] = {}

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for d in g.get(m, ()):
            if state.get(d) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack + [m, d]))
            if state.get(d) is None:
                visit(d, stack + [m])
        state[m] = 2

    for m in g:
        if m not in state:
            visit(m, [])


def test_sim_never_imports_gimbalctl():
    for p in sorted((REPO / "sim").rglob("*.py")):
        assert not {m for m in runtime_imports(p) if m.startswith("gimbalctl")}, p


@pytest.mark.parametrize("root", ["gimbalctl", "sim"])
def test_no_module_is_over_700_lines(root):
    sizes = {p.relative_to(REPO): len(p.read_text().splitlines()) for p in (REPO / root).rglob("*.py")}
    assert max(sizes.values()) <= MAX_LINES, {str(k): v for k, v in sizes.items() if v > MAX_LINES}


def test_module_docstrings_state_the_contract_briefly():
    long = {}
    for p in sorted(PKG.rglob("*.py")):
        doc = ast.get_docstring(ast.parse(p.read_text()))
        assert doc, f"{p} has no module docstring"
        if len(doc.splitlines()) > MAX_DOCSTRING_LINES:
            long[str(p.relative_to(REPO))] = len(doc.splitlines())
    assert not long, f"module docstrings over {MAX_DOCSTRING_LINES} lines (move the reasoning to docs/): {long}"


def render_graph() -> str:
    """The import graph by layer, as docs/architecture.md shows it."""
    g = graph()
    lines = []
    for i, (name, _) in reversed(list(enumerate(LAYERS))):
        mods = sorted(m for m in g if layer_of(m) == i)
        for m in mods:
            deps = sorted(d.replace("gimbalctl.", "") if d != "gimbalctl" else d for d in g[m])
            short = m.replace("gimbalctl.", "") if m != "gimbalctl" else m
            lines.append(f"{short:<22} -> {', '.join(deps) if deps else '(nothing)'}")
        lines.append(f"{'':<22}    --- {name}")
    return "\n".join(lines)


def test_docs_show_the_real_import_graph():
    doc = (REPO / "docs" / "architecture.md").read_text()
    start = doc.index("<!-- import-graph -->") + len("<!-- import-graph -->")
    end = doc.index("<!-- /import-graph -->")
    shown = doc[start:end].strip().strip("`").strip()
    assert shown == render_graph(), "docs/architecture.md is stale: run `python tests/test_architecture.py`"


if __name__ == "__main__":  # rewrite the graph block of docs/architecture.md
    path = REPO / "docs" / "architecture.md"
    doc = path.read_text()
    a = doc.index("<!-- import-graph -->") + len("<!-- import-graph -->")
    b = doc.index("<!-- /import-graph -->")
    path.write_text(doc[:a] + "\n```\n" + render_graph() + "\n```\n" + doc[b:])
    sys.stdout.write(render_graph() + "\n")
