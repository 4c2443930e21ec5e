"""The house's imports run one way, layer by layer (the package is laid out by stage):

    cli -> experiments -> pipeline -> run folders (io.runfolder, io.sources, io.minari,
    io.deploy, trained) -> stage 2 in a learned model -> stages 1, 2, 3 -> shared types (dataset, envs,
    nets, evaluate, presets, observations) -> files (io.artifacts, io.logs) -> config and its helpers

Every import of every module counts, at any depth (a lazy import inside a function is still a
dependency), read from the source with ``ast``.  A module imports only its own layer or
layers below; no stage imports a later stage; no module imports itself back through others.
"""

from __future__ import annotations

import ast
from pathlib import Path

import gaac

SRC = Path(gaac.__file__).parent
CLI = {
    "gaac.cli",
    "gaac.cli.grid",
    "gaac.cli.tools",
    "gaac.cli.parse",
    "gaac.cli.__main__",
    "gaac.command",
}


def module_name(path: Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in SRC.rglob("*.py")}


def imports(name: str) -> set[str]:
    """The gaac modules that module ``name`` imports, anywhere in its source."""
    out = set()
    for node in ast.walk(ast.parse(MODULES[name].read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}  # 'from gaac import x'
    return {m for m in out if m in MODULES and m != name and m != "gaac"}


GRAPH = {name: imports(name) for name in MODULES}


LAYERS = (
    ("gaac._version", "gaac.errors", "gaac.limits", "gaac.streams", "gaac.cores", "gaac.progress"),
    ("gaac.schema", "gaac.config", "gaac.budget"),
    ("gaac.io", "gaac.io.artifacts", "gaac.io.logs"),
    (
        "gaac.dataset",
        "gaac.observations",
        "gaac.envs",
        "gaac.vector",
        "gaac.nets",
        "gaac.evaluate",
        "gaac.presets",
    ),
    ("gaac.stage1", "gaac.stage2", "gaac.stage3"),
    ("gaac.stage2.model",),
    ("gaac.io.runfolder", "gaac.io.sources", "gaac.io.minari", "gaac.io.deploy", "gaac.trained"),
    ("gaac.pipeline",),
    ("gaac.experiments",),
    ("gaac.cli", "gaac.command"),
)
"""Bottom to top; an entry is a module or a package (its modules, unless a later entry is a
longer match).  ``gaac`` itself, the facade, is exempt: it imports ``run`` lazily."""


def layer(name: str) -> int:
    best, rank = "", -1
    for i, entries in enumerate(LAYERS):
        for e in entries:
            if (name == e or name.startswith(e + ".")) and len(e) > len(best):
                best, rank = e, i
    return rank


def test_every_module_has_a_layer():
    assert [n for n in MODULES if n != "gaac" and layer(n) < 0] == []


def test_imports_go_down_the_layers_only():
    up = {
        n: sorted(d for d in deps if layer(d) > layer(n))
        for n, deps in GRAPH.items()
        if n != "gaac"
    }
    assert {n: d for n, d in up.items() if d} == {}


def test_no_stage_imports_a_later_stage():
    def stage(name: str) -> int:
        part = name.split(".")[1] if name.count(".") else ""
        return int(part[-1]) if part.startswith("stage") else 0

    later = {
        n: sorted(
            d for d in deps if stage(d) > stage(n) > 0 and not n.startswith("gaac.stage2.model")
        )
        for n, deps in GRAPH.items()
    }
    assert {n: d for n, d in later.items() if d} == {}


def test_the_core_never_imports_the_experiments_or_the_cli():
    core = [n for n in MODULES if not n.startswith("gaac.experiments") and n not in CLI]
    bad = {n: sorted(GRAPH[n] & (CLI | {m for m in MODULES if "experiments" in m})) for n in core}
    assert {n: b for n, b in bad.items() if b} == {}


def test_the_experiments_never_import_the_cli():
    bad = {n: sorted(GRAPH[n] & CLI) for n in MODULES if n.startswith("gaac.experiments")}
    assert {n: b for n, b in bad.items() if b} == {}


def test_no_import_circle():
    """Depth-first search over the import graph; a back edge is a circle, reported whole."""
    state: dict[str, int] = {}
    circles = []

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for dep in sorted(GRAPH[node]):
            if state.get(dep) == 1:
                circles.append(path[path.index(dep) :] + [dep])
            elif dep not in state:
                visit(dep, [*path, dep])
        state[node] = 2

    for name in sorted(GRAPH):
        if name not in state:
            visit(name, [name])
    assert circles == []


def test_the_ga_needs_nothing_but_torch_and_its_config():
    assert GRAPH["gaac.stage2.ga"] <= {"gaac.config", "gaac.errors"}


def test_the_walk_sees_lazy_imports():
    """The test would be blind if function-level imports were missed: the CLI imports the
    experiments only inside its command functions."""
    assert "gaac.experiments.report" in GRAPH["gaac.cli.grid"]
