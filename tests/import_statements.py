"""The import statements of a syntax tree, for the tests that read every module of the
repository (tests/test_layout.py, tests/agents/test_imports.py).

An import is a statement, and no expression holds a statement: so the statements are
found by walking the statement lists only (bodies, else and finally blocks, handlers,
match cases), a tenth of the nodes that ``ast.walk`` visits. ``ast.walk`` is the slow,
obvious reference (tests/test_import_statements.py holds the two to the same statements).
"""

from __future__ import annotations

import ast
import gc
from collections.abc import Iterable, Iterator
from pathlib import Path

_BLOCKS = ("body", "handlers", "orelse", "finalbody", "cases")  # statements, in source order


def import_statements(tree: ast.AST) -> Iterator[ast.Import | ast.ImportFrom]:
    """Every ``import`` and ``from ... import`` statement in ``tree``, in source order."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
            continue
        inner = []
        for field in _BLOCKS:
            block = getattr(node, field, None)
            if isinstance(block, list):
                inner += block
        stack += reversed(inner)


def parsed(paths: Iterable[Path]) -> dict[Path, ast.Module]:
    """{path: its syntax tree} of each file, parsed with the garbage collector paused: the
    trees' nodes, made by the hundred thousand and all kept, would set off collections that
    walk them again and again (about half the time of parsing the repository's modules)."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        return {path: ast.parse(path.read_text(encoding="utf-8")) for path in paths}
    finally:
        if was_enabled:
            gc.enable()
