"""The package's shape (DESIGN.md's parts): every module imports, the library imports
without Hydra, the import graph has no cycle and its arrows go one way, and the apps stay
thin entry points."""

import ast
import importlib
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import neuroflip

SRC = Path(neuroflip.__file__).resolve().parent
# which parts each part may import (DESIGN.md: apps -> bench -> pipeline -> (learn, viz,
# io) -> sim); "neuroflip" is the package's root module (its version)
ALLOWED = {
    "sim": {"sim"},
    "io": {"io", "sim"},
    "learn": {"learn", "io", "sim"},
    "viz": {"viz", "io", "sim"},
    "pipeline": {"pipeline", "learn", "viz", "io", "sim"},
    "bench": {"bench", "pipeline", "learn", "viz", "io", "sim"},
    "apps": {"apps", "bench", "pipeline", "learn", "viz", "io", "sim"},
}
APPS_MAX_LINES = 150


def all_modules():
    return sorted(m.name for m in pkgutil.walk_packages([str(SRC)], "neuroflip."))


def module_path(name):
    rel = Path(*name.split(".")[1:])
    pkg = SRC / rel / "__init__.py"
    return pkg if pkg.is_file() else SRC / rel.with_suffix(".py")


def import_graph():
    """module -> the neuroflip modules it imports anywhere in its text (functions included)."""
    mods = set(all_modules()) | {"neuroflip"}
    graph = {}
    for m in mods:
        path = SRC / "__init__.py" if m == "neuroflip" else module_path(m)
        tree = ast.parse(path.read_text())
        out = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                # `from neuroflip.sim import poisson` imports neuroflip.sim.poisson
                names = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in mods
                         else node.module for a in node.names]
            else:
                continue
            out.update(n for n in names if n in mods and n != m)
        graph[m] = out
    return graph


def part(module):
    bits = module.split(".")
    return bits[1] if len(bits) > 1 else "neuroflip"


def find_cycle(graph):
    """A list of modules forming a cycle, or None (depth-first search)."""
    state, stack = {}, []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state:
                found = visit(n)
                if found:
                    return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def test_every_module_imports():
    mods = all_modules()
    assert {"neuroflip.bench.pareto", "neuroflip.pipeline.config", "neuroflip.apps.bench"} \
        <= set(mods)
    for m in mods:
        importlib.import_module(m)


def test_the_library_imports_without_hydra():
    code = (
        "import sys, pkgutil, importlib\n"
        "sys.modules['hydra'] = None  # any `import hydra...` now raises ImportError\n"
        "import neuroflip\n"
        "for m in pkgutil.walk_packages(neuroflip.__path__, 'neuroflip.'):\n"
        "    if not m.name.startswith('neuroflip.apps'):\n"
        "        importlib.import_module(m.name)\n"
        "assert 'neuroflip.bench.pareto' in sys.modules and 'hydra.core' not in sys.modules\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]


def test_import_graph_has_no_cycle():
    assert find_cycle(import_graph()) is None


def test_cycle_finder_finds_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


@pytest.mark.parametrize("src_part", sorted(ALLOWED))
def test_arrows_go_one_way(src_part):
    bad = sorted(f"{m} -> {n}" for m, ns in import_graph().items() if part(m) == src_part
                 for n in ns if part(n) not in ALLOWED[src_part] | {"neuroflip"})
    assert not bad, bad


def test_apps_are_thin():
    long = {p.name: n for p in (SRC / "apps").glob("*.py")
            if (n := len(p.read_text().splitlines())) >= APPS_MAX_LINES}
    assert not long, long
