"""The type stubs (_tether.pyi) name exactly what the extension defines."""

import ast
import inspect
from pathlib import Path

import tether._tether as ext

STUB = Path(inspect.getfile(ext)).with_name("_tether.pyi")


def public(names):
    return {n for n in names if not n.startswith("_") or n in ("__mul__",)}


def test_stub_matches_the_extension():
    tree = ast.parse(STUB.read_text())
    classes = {c.name: c for c in tree.body if isinstance(c, ast.ClassDef)}
    functions = {f.name for f in tree.body if isinstance(f, ast.FunctionDef)}
    defined = {n for n in dir(ext) if not n.startswith("_")}
    assert defined == set(classes) | functions
    for name, node in classes.items():
        if issubclass(getattr(ext, name), Exception):
            continue
        stubbed = public(
            {f.name for f in node.body if isinstance(f, ast.FunctionDef)}
            | {a.target.id for a in node.body if isinstance(a, ast.AnnAssign)}
        )
        assert public(dir(getattr(ext, name))) - public(dir(object)) == stubbed - public(dir(object)), name
