"""The import graph of `jaxloc`, read from its source with `ast` (nothing is imported).

Every `import` and `from ... import` counts, at module level or inside a function, and so
does every jaxloc module a module names in a string when it imports `importlib` (a module
loaded by name). A package's `__init__.py` is the package itself. `from jaxloc.pkg import
name` is an edge to the submodule `jaxloc.pkg.name` where there is one, else to
`jaxloc.pkg`; the parent packages Python also runs on the way are not edges of the cycle
rule.

The rules: every module belongs to one layer of `LAYERS` and imports only from its own
layer and those below (the simulators, `jaxloc.envs`, stand alone); no cycle among jaxloc
modules; the figures (`jaxloc.plots`) are drawn from saved results, so they need no JAX
and nothing of what runs a sweep; `benchmarks/` uses jaxloc's public names only.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SOURCE = Path(__file__).resolve().parents[1] / "jaxloc"
# Importing any of these starts (or needs) JAX.
JAX_STACK = {"jax", "jaxlib", "flax", "optax", "orbax", "chex", "gymnax"}
# What runs a sweep: the figures must not depend on it.
NOT_FOR_PLOTS = ("jaxloc.experiments", "jaxloc.runtime.program", "jaxloc.sweep")
# The layers, lowest first (the package's docstring names them for users).
LAYERS = (
    ("jaxloc.envs",),
    ("jaxloc.models",),
    ("jaxloc.algorithms",),
    ("jaxloc.tasks",),
    ("jaxloc.learners",),
    ("jaxloc.runtime",),
    ("jaxloc.experiments",),
    ("jaxloc.plots",),
    (
        "jaxloc.sweep",
        "jaxloc.ablation",
        "jaxloc.localization",
        "jaxloc.learner_comparison",
        "jaxloc.corner_payoff",
        "jaxloc.route_errors",
        "jaxloc.__main__",
    ),
)
# Edges that break a rule, each with the reason it stays: (importer, imported) -> reason.
KNOWN_EXCEPTIONS: dict[tuple[str, str], str] = {}


def module_files() -> dict[str, Path]:
    """Module name -> source file, for every module of the package."""
    out = {}
    for path in sorted(SOURCE.rglob("*.py")):
        parts = ("jaxloc", *path.relative_to(SOURCE).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = module_files()


def within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def jaxloc_module(name: str) -> str | None:
    """The jaxloc module that importing `name` loads last (its longest known prefix)."""
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        candidate = ".".join(parts[:n])
        if candidate in MODULES:
            return candidate
    return None


def module_level(tree: ast.AST):
    """The nodes that run on import: all but the insides of functions."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            todo += ast.iter_child_nodes(node)


def imported_names(module: str, tree: ast.AST, module_level_only: bool = False) -> set[str]:
    """The full names `module` imports: `jax.numpy`, `jaxloc.plots.common`, ..."""
    package = module if MODULES[module].name == "__init__.py" else module.rpartition(".")[0]
    names = set()
    for node in module_level(tree) if module_level_only else ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module
            if node.level:  # relative: `from . import x`, `from ..y import x`
                parent = package.rsplit(".", node.level - 1)[0]
                base = f"{parent}.{base}" if base else parent
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                names.add(sub if sub in MODULES else base)
    return names


def named_modules(tree: ast.AST) -> set[str]:
    """The jaxloc modules a module names in strings, when it loads modules by name."""
    imports = (node for node in ast.walk(tree) if isinstance(node, ast.Import))
    if "importlib" not in {alias.name for node in imports for alias in node.names}:
        return set()
    return {
        node.value
        for node in ast.walk(tree)
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in MODULES
    }


def read(module: str) -> ast.AST:
    return ast.parse(MODULES[module].read_text(), filename=str(MODULES[module]))


TREES = {m: read(m) for m in MODULES}
IMPORTS = {m: imported_names(m, tree) | named_modules(tree) for m, tree in TREES.items()}


def edges(module: str) -> set[str]:
    """The jaxloc modules `module` imports (not itself)."""
    return {jaxloc_module(name) for name in IMPORTS[module]} - {None, module}


GRAPH = {m: edges(m) for m in MODULES}


def allowed(importer: str, imported: str) -> bool:
    return (importer, imported) in KNOWN_EXCEPTIONS


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of `graph` as [a, b, ..., a], or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_graph_sees_the_package():
    # Guards the rules below against passing on an empty or misread graph.
    assert {"jaxloc", "jaxloc.plots", "jaxloc.plots.common", "jaxloc.envs.sonar"} <= set(MODULES)
    assert "jaxloc.envs.hospital" in GRAPH["jaxloc.envs.sonar"]
    assert "jaxloc.plots" in GRAPH["jaxloc.sweep"]  # imported inside a function
    # `from jaxloc.experiments import common` is the submodule, not the package.
    assert "jaxloc.experiments.common" in GRAPH["jaxloc.experiments.grid_world"]
    assert "jaxloc.experiments" not in GRAPH["jaxloc.experiments.grid_world"]
    assert "jax" in {name.split(".")[0] for name in IMPORTS["jaxloc.models.elman"]}


def test_find_cycle_finds_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle():
    graph = {m: {t for t in targets if not allowed(m, t)} for m, targets in GRAPH.items()}
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def layer(module: str) -> int | None:
    """The index in `LAYERS` of `module`'s layer; None for the package root `jaxloc`."""
    if module == "jaxloc":
        return None
    found = [i for i, names in enumerate(LAYERS) for n in names if within(module, n)]
    assert len(found) == 1, f"{module} is in {len(found)} layers of LAYERS, not one"
    return found[0]


def test_every_module_has_a_layer():
    for module in MODULES:
        layer(module)
    assert layer("jaxloc.envs.sonar") == 0 and layer("jaxloc.sweep") == len(LAYERS) - 1


def test_the_root_loads_its_modules_by_name_only():
    # `jaxloc` re-exports the modules that lived at its top lazily, by name only: nothing
    # runs on `import jaxloc`.
    assert not {jaxloc_module(n) for n in imported_names("jaxloc", TREES["jaxloc"])} - {None}
    assert "jaxloc.models.elman" in GRAPH["jaxloc"]  # the names count as edges
    assert "jaxloc.sweep" in GRAPH["jaxloc.__main__"]


BENCHMARKS = SOURCE.parent / "benchmarks"


@pytest.mark.parametrize("script", sorted(p.name for p in BENCHMARKS.glob("*.py")))
def test_benchmarks_use_public_names_only(script):
    tree = ast.parse((BENCHMARKS / script).read_text())
    aliases = {}  # local name -> jaxloc module
    private = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            aliases.update(
                {a.asname or a.name: a.name for a in node.names if a.name.startswith("jaxloc")}
            )
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("jaxloc"):
            for a in node.names:
                if a.name.startswith("_"):
                    private.add(f"{node.module}.{a.name}")
                aliases[a.asname or a.name] = f"{node.module}.{a.name}"
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and node.attr.startswith("_")
            and not node.attr.startswith("__")
            and isinstance(node.value, ast.Name)
            and node.value.id in aliases
        ):
            private.add(f"{aliases[node.value.id]}.{node.attr}")
    assert not private, f"benchmarks/{script} uses private names: {sorted(private)}"


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m != "jaxloc"))
def test_imports_point_down(module):
    up = {
        t
        for t in GRAPH[module]
        if t != "jaxloc" and layer(t) > layer(module) and not allowed(module, t)
    }
    assert not up, f"{module} (layer {layer(module)}) imports {sorted(up)} from above"


# The algorithms drive any world through the gymnax protocol of `jaxloc.envs`; the
# world-specific parts of a task (its reports along the path) live in `jaxloc.tasks`.
WORLD_FREE = ("jaxloc.algorithms.control", "jaxloc.algorithms.rl", "jaxloc.algorithms.metrics")


@pytest.mark.parametrize("module", WORLD_FREE)
def test_the_rollouts_know_no_world(module):
    worlds = {t for t in GRAPH[module] if within(t, "jaxloc.envs") or within(t, "jaxloc.tasks")}
    assert not worlds, f"{module} imports {sorted(worlds)}"


PLOTS = sorted(m for m in MODULES if within(m, "jaxloc.plots"))


@pytest.mark.parametrize("module", PLOTS)
def test_figures_import_no_jax(module):
    jax = {n for n in IMPORTS[module] if n.split(".")[0] in JAX_STACK}
    assert not jax, f"{module} imports {sorted(jax)}"


def loaded_on_import(module: str) -> set[str]:
    """The jaxloc modules that `import module` runs: module-level imports, followed, and the
    parent packages of each."""
    seen: set[str] = set()
    todo = [module]
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        parts = m.split(".")
        todo += [".".join(parts[:n]) for n in range(1, len(parts))]
        names = imported_names(m, TREES[m], module_level_only=True)
        todo += [t for t in map(jaxloc_module, names) if t is not None]
    return seen


@pytest.mark.parametrize("module", PLOTS)
def test_importing_figures_loads_no_jax(module):
    # Modules the figures use (`jaxloc.runtime.results`) may import JAX inside a function they
    # never call from here; at module level, none may.
    loads = {
        (m, n)
        for m in loaded_on_import(module)
        for n in imported_names(m, TREES[m], module_level_only=True)
        if n.split(".")[0] in JAX_STACK
    }
    assert not loads, f"importing {module} loads JAX via {sorted(loads)}"


def reachable(module: str) -> set[str]:
    seen, todo = set(), [module]
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo += GRAPH[m]
    return seen - {module}


@pytest.mark.parametrize("module", PLOTS)
def test_figures_need_nothing_that_runs_a_sweep(module):
    # Followed through every import (jaxloc.plots -> jaxloc.runtime.cli -> ... included).
    bad = {
        t
        for t in reachable(module)
        if any(within(t, p) for p in NOT_FOR_PLOTS) and not allowed(module, t)
    }
    assert not bad, f"{module} reaches {sorted(bad)}"


def test_known_exceptions_are_still_needed():
    stale = {edge for edge in KNOWN_EXCEPTIONS if edge[1] not in GRAPH.get(edge[0], set())}
    assert not stale, f"KNOWN_EXCEPTIONS lists edges that are gone: {sorted(stale)}"


def test_every_sweep_is_an_experiment():
    """The runner, the CLI and the ablations use an experiment through the `Experiment`
    protocol's members alone; each registered module has all of them."""
    from jaxloc.experiments import EXPERIMENTS
    from jaxloc.runtime.protocol import Experiment

    for name, module in EXPERIMENTS.items():
        assert isinstance(module, Experiment), name
        assert module.METRICS and all(isinstance(m, str) for m in module.METRICS), name
        assert (module.finish is None) == (module.EXTRA_FILES == ()), name
