"""The test tree's own rules: process tests are named for it, and no test module imports
another (shared helpers are modules of their own, without the test_ prefix)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from conftest import LONGEST_FIRST
from import_statements import import_statements, parsed

TESTS = Path(__file__).resolve().parent


def module_marks_processes(tree: ast.Module) -> bool:
    """Whether the module sets ``pytestmark = pytest.mark.processes`` at its top level."""
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "pytestmark" for t in node.targets
        ):
            return "processes" in ast.unparse(node.value)
    return False


@pytest.fixture(scope="module")
def trees():
    """{path: its syntax tree}, every module of the test tree parsed once."""
    return parsed(sorted(TESTS.rglob("*.py")))


def test_a_module_of_process_tests_is_named_for_it(trees):
    wrong = []
    for path in sorted(TESTS.rglob("test_*.py")):
        marked = module_marks_processes(trees[path])
        if marked != path.stem.endswith("_processes"):
            wrong.append(f"{path.relative_to(TESTS)}: marked {marked}")
    assert wrong == []


def test_no_test_module_imports_another(trees):
    found = []
    for path, tree in trees.items():
        for node in import_statements(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif node.module:
                names = [node.module]
            found += [f"{path.relative_to(TESTS)}: {n}" for n in names if n.startswith("test_")]
    assert found == []


def test_the_files_scheduled_first_exist():
    assert [name for name in LONGEST_FIRST if not (TESTS / name).is_file()] == []
