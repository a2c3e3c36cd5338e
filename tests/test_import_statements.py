"""import_statements (tests/import_statements.py) finds what ast.walk finds: every import
statement, wherever it stands."""

import ast
from pathlib import Path

from import_statements import import_statements

NESTED = """
import a
from b import c
if x:
    import d
elif y:
    from e import f
else:
    import g
for i in range(3):
    import h
else:
    import i
while z:
    import j
else:
    import k
try:
    import l
except ImportError:
    import m
else:
    import o
finally:
    import p
try:
    pass
except* ValueError:
    import n
with w:
    import q
async def co():
    async with v:
        import r
    async for u in v:
        import s
class K:
    import t
    def method(self):
        def inner():
            import u
        return lambda: __import__("not-a-statement")
match value:
    case 1:
        import v
    case _:
        from . import w
x = [__import__("nor-this") for _ in ()]
"""


def walked(tree):
    return [n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))]


def where(nodes):
    return [(n.lineno, n.col_offset, ast.dump(n)) for n in nodes]


def test_every_import_statement_of_every_kind_of_block():
    tree = ast.parse(NESTED)
    found = list(import_statements(tree))
    assert len(found) == 21  # a to w: every import above
    assert where(found) == sorted(where(walked(tree)))  # in source order


def test_the_same_statements_as_ast_walk_in_real_modules():
    here = Path(__file__).resolve().parent
    for path in (
        here / "conftest.py",
        here / "test_layout.py",
        here.parent / "deploy" / "swarm.py",
    ):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        assert where(import_statements(tree)) == sorted(where(walked(tree))), path
