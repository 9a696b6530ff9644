"""The package's layers (style: image I/O and scene data ← reference ← validators ← benchmarks ← cli).

Read from the source with `ast`, imports inside functions counted: no import cycle; the library
never imports the command line; the validators judge without the oracle, except through the one
adapter module named for it; the oracle's maths imports no runtime, and importing it changes nothing
in the process.
"""

import ast
import os
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = {"gi_oracle": "gi_oracle", "gi_oracle.reference": "reference", "gi_oracle.validators": "validators",
            "gi_oracle.benchmarks": "benchmarks", "gi_oracle.scenes": "scenes"}
ORACLE_ADAPTER = "gi_oracle.validators.oracle"


def _modules():
    mods = {}
    for package, folder in PACKAGES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT / folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            mods[".".join([package, *parts])] = path
    return mods


def _imports(name, path, mods):
    """Modules of the package that `name` imports anywhere in its file (functions included)."""
    base = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            module = node.module or ""
            if node.level:
                prefix = base
                for _ in range(node.level - 1):
                    prefix = prefix.rpartition(".")[0]
                module = f"{prefix}.{module}" if module else prefix
            subs = [f"{module}.{a.name}" for a in node.names if f"{module}.{a.name}" in mods]
            found.update(subs)
            if len(subs) < len(node.names):
                found.add(module)
    return {m for m in found if m in mods and m != name}


@pytest.fixture(scope="module")
def graph():
    mods = _modules()
    return {name: _imports(name, path, mods) for name, path in mods.items()}


def _cycles(graph):
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_graph_is_read(graph):
    # the checks below mean something only if the graph holds the package and its edges
    assert {"gi_oracle.cli", "gi_oracle.reference.render", "gi_oracle.scenes.loader"} <= set(graph)
    assert "gi_oracle.reference.intersection" in graph["gi_oracle.reference.whitted"]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_cycle(graph):
    assert _cycles(graph) == []


@pytest.mark.parametrize("layer", ["gi_oracle.reference", "gi_oracle.scenes", "gi_oracle.validators",
                                   "gi_oracle.benchmarks", "gi_oracle.images", "gi_oracle.progress"])
def test_the_library_knows_no_command_line(graph, layer):
    offenders = {m: sorted(d for d in deps if d == "gi_oracle.cli" or d.startswith("gi_oracle.cli."))
                 for m, deps in graph.items() if m == layer or m.startswith(layer + ".")}
    assert {m: d for m, d in offenders.items() if d} == {}


def test_the_oracle_is_below_the_validators_and_benchmarks(graph):
    upward = {m: sorted(d for d in deps if d.startswith(("gi_oracle.validators", "gi_oracle.benchmarks")))
              for m, deps in graph.items() if m.startswith(("gi_oracle.reference", "gi_oracle.scenes"))}
    assert {m: d for m, d in upward.items() if d} == {}


def test_validators_judge_without_the_oracle(graph):
    users = {m: sorted(d for d in deps if d.startswith("gi_oracle.reference"))
             for m, deps in graph.items() if m.startswith("gi_oracle.validators") and m != ORACLE_ADAPTER}
    assert {m: d for m, d in users.items() if d} == {}



def test_the_maths_imports_no_runtime(graph):
    # how the oracle runs (devices, kept programs, XLA's flags) is a layer above what it computes
    assert "gi_oracle.reference.execution" in graph["gi_oracle.runtime.programs"]
    runtime = {m: sorted(d for d in deps if d == "gi_oracle.runtime" or d.startswith("gi_oracle.runtime."))
               for m, deps in graph.items() if m.startswith("gi_oracle.reference")}
    assert {m: d for m, d in runtime.items() if d} == {}


IMPORT = """
import os, jax
from jax._src import monitoring
before = dict(os.environ), dict(jax.config.values), len(monitoring.get_event_listeners())
import gi_oracle.reference, gi_oracle.reference.render
from gi_oracle.reference import distribution, estimator, intersection, path, radiosity, whitted
after = dict(os.environ), dict(jax.config.values), len(monitoring.get_event_listeners())
for name, was, now in zip(("os.environ", "jax.config", "monitoring listeners"), before, after):
    changed = sorted(k for k in set(was) | set(now) if was.get(k) != now.get(k)) if isinstance(was, dict) else now - was
    print(name, f"changed: {changed}" if changed else "unchanged")
"""


def test_importing_the_oracle_changes_neither_the_environment_nor_jax_config():
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "XLA_"))}
    done = subprocess.run([sys.executable, "-c", IMPORT], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.splitlines() == ["os.environ unchanged", "jax.config unchanged", "monitoring listeners unchanged"]
