"""The layers and what each may import.

From the bottom: bus (messages, keys, sessions: the only package that knows Zenoh),
agents (the controllers and the run configuration: what ships to a robot), world,
recorder, deploy. A package imports only packages below it: bus nothing of agents,
world, recorder or deploy; agents nothing of world, recorder or deploy; world nothing of
recorder or deploy; recorder nothing of deploy. No two modules import each other, by
any path, even inside functions.
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest
from import_statements import import_statements, parsed

ROOT = Path(__file__).resolve().parents[2]
LAYERS = ("bus", "agents", "world", "recorder", "deploy")  # each may import those before it


def module_name(path):
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(tree):
    """Every module an import statement of ``tree`` names, wherever the statement is
    (``from a import b`` names a and, if it is one, the module a.b)."""
    for node in import_statements(tree):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module
            yield from (f"{node.module}.{alias.name}" for alias in node.names)


def modules():
    return {module_name(p): p for layer in LAYERS for p in sorted((ROOT / layer).rglob("*.py"))}


@pytest.fixture(scope="module")
def imports():
    """{module: the modules it imports}, every module of the packages parsed once."""
    paths = modules()
    trees = parsed(paths.values())
    return {name: list(imported_modules(trees[path])) for name, path in paths.items()}


def test_no_package_imports_a_package_above_it(imports):
    assert len(imports) > 80
    for name, imported in imports.items():
        allowed = LAYERS[: LAYERS.index(name.split(".")[0]) + 1]
        for module in imported:
            top = module.split(".")[0]
            assert top not in LAYERS or top in allowed, f"{name} imports {module}"


def cycles(graph):
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while not component or component[-1] != v:
                component.append(stack.pop())
                on_stack.discard(component[-1])
            if len(component) > 1:
                found.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_no_import_circle_between_modules(imports):
    graph = {
        name: {m for m in imported if m in imports and m != name}
        for name, imported in imports.items()
    }
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles(graph) == []


@pytest.mark.processes
def test_the_agent_process_loads_no_higher_package_and_no_numpy():
    code = (
        "import sys, agents.node, agents.__main__, agents.controllers, agents.shapes\n"
        "print(' '.join(sorted({m.split('.')[0] for m in sys.modules})))"
    )
    loaded = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    ).stdout.split()
    assert "agents" in loaded and "zenoh" in loaded
    for package in ("world", "recorder", "deploy", "numpy"):
        assert package not in loaded


@pytest.mark.processes
def test_python_m_recorder_replay_loads_replay_once():
    """Its __main__ is a thin entry that nothing imports back: the command's code is
    loaded once, as the modules recorder.replay.play and recorder.replay.drive."""
    timing = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "recorder.replay", "--help"],
        capture_output=True, text=True, check=True, cwd=ROOT,
    ).stderr  # fmt: skip
    loaded = {line.rsplit("|", 1)[-1].strip() for line in timing.splitlines()}
    assert {"recorder.replay.play", "recorder.replay.drive"} <= loaded
    assert "recorder.replay.__main__" not in loaded
