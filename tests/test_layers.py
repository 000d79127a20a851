"""The package graph the README describes: data flows one way. Every import of every module of ``benchmark/`` and
``baselines/`` is read from its source (function-level imports included, ``ast`` only: nothing is imported), and
the test fails on an import circle, on ``benchmark`` importing the zoo, and on a stage importing a later one."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

# The stages in the order data flows (docs/architecture.md); a module may import its own stage and earlier ones.
STAGES = [
    (0, ("benchmark", "benchmark.errors", "benchmark.files", "benchmark.console", "benchmark.weights",
         "benchmark.signals")),
    (1, ("benchmark.scenes",)),
    (2, ("benchmark.labels",)),
    (3, ("benchmark.sim", "benchmark.sources")),
    (4, ("benchmark.data",)),
    (5, ("benchmark.inputs",)),
    (6, ("benchmark.eval.metrics", "benchmark.eval.outcomes", "benchmark.eval.significance",
         "benchmark.eval.figures", "benchmark.eval.show")),
    (7, ("benchmark.registry", "benchmark.eval.rules", "benchmark.eval.predictions", "baselines.cnn_rnn",
         "baselines.towers", "baselines.regression", "baselines.rules", "baselines.physics_oracle",
         "baselines.feedback_net", "baselines.scene_features")),
    # training: the run config, the recipe, the run; the depth estimator (a network trained on the dataset's images,
    # whose predictions a run hands down to its data module); the nearest neighbour, a rule that reads a trained
    # network's features
    (8, ("benchmark.tracking", "benchmark.liveness", "benchmark.train", "benchmark.depth",
         "baselines.nearest_neighbour", "baselines")),  # baselines/__init__: imports the whole zoo to register it
    (9, ("benchmark.sweep", "benchmark.leaderboard", "benchmark.submission", "benchmark.results")),
    (10, ("benchmark.engines",)),
    (11, ("benchmark.cli",)),
]


def modules() -> dict[str, Path]:
    out = {}
    for pkg in ("benchmark", "baselines"):
        for path in (REPO / pkg).rglob("*.py"):
            parts = path.relative_to(REPO).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def imports(mods: dict[str, Path]) -> dict[str, set[str]]:
    """{module: the project modules it imports anywhere in its file}."""
    def resolve(name: str) -> str | None:
        while name:
            if name in mods:
                return name
            name = name.rpartition(".")[0]
        return None

    graph = {}
    for name, path in mods.items():
        found = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                found |= {resolve(a.name) for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
                    package = package[:len(package) - node.level + 1]
                    base = ".".join(package + ([node.module] if node.module else []))
                found |= {resolve(f"{base}.{a.name}") or resolve(base) for a in node.names}
        graph[name] = {m for m in found if m and m != name}
    return graph


def stage_of(module: str) -> int:
    best = None
    for stage, prefixes in STAGES:
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and (best is None or len(p) > best[1]):
                best = (stage, len(p))
    assert best is not None, f"{module}: in no stage of tests/test_layers.py STAGES"
    return best[0]


@pytest.fixture(scope="module")
def graph():
    return imports(modules())


def test_the_reader_sees_function_level_imports(graph):
    # prepare.py imports the data build inside ensure_dataset (only a missing default dataset needs it); the
    # graph must hold that edge as it holds run.py's top-level ones
    assert "benchmark.data.build" in graph["benchmark.train.prepare"]
    assert "benchmark.inputs.datamodule" in graph["benchmark.train.run"]


def test_no_import_circle(graph):
    index, low, stack, on, circles, counter = {}, {}, [], set(), [], [0]

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                circles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert circles == []


def test_benchmark_never_imports_the_zoo(graph):
    bad = {m: sorted(x for x in deps if x.startswith("baselines"))
           for m, deps in graph.items() if m.startswith("benchmark")}
    assert {m: d for m, d in bad.items() if d} == {}


def test_no_stage_imports_a_later_stage(graph):
    later = sorted(f"{m} (stage {stage_of(m)}) imports {x} (stage {stage_of(x)})"
                   for m, deps in graph.items() for x in deps if stage_of(x) > stage_of(m))
    assert later == []


def test_own_modules_are_imported_at_the_top_unless_that_would_make_a_light_module_heavy():
    """A function-level import of the project's own module is there only to keep its file light: the file imports
    no heavy backend at module level (transitively; for the command modules numpy counts as heavy, since
    ``--help`` imports them all) and the target does. ``experiments/hoist_imports.py`` moves the others up."""
    import sys

    sys.path.insert(0, str(REPO / "experiments"))
    try:
        import hoist_imports as h
    finally:
        sys.path.pop(0)
    mods = h.module_files()
    heavy = h.heavy_modules(mods)
    h.HEAVY.add("numpy")
    try:
        heavy_for_cli = h.heavy_modules(mods)
    finally:
        h.HEAVY.discard("numpy")
    needless = []
    for name, path in mods.items():
        strict = heavy_for_cli if name.startswith("benchmark.cli") else heavy
        tree = ast.parse(path.read_text())
        for fn, node in h.function_imports(tree):
            targets = [h._target(node, a, mods) for a in node.names]
            if name in strict or not any(t in strict for t in targets):
                needless.append(f"{path.relative_to(REPO)}:{node.lineno} ({fn.name}) imports {', '.join(targets)}")
    assert not needless, "move these to the top of their file:\n" + "\n".join(needless)
