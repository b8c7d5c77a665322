"""Every public function, class and method of the package says what it is for."""

import ast
from pathlib import Path

SRC = Path(__file__).parent.parent / "src" / "bail"


def public_definitions(tree, prefix=""):
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and not node.name.startswith("_"):
            yield prefix + node.name, node
            if isinstance(node, ast.ClassDef):
                yield from public_definitions(node, prefix + node.name + ".")


def test_public_definitions_have_docstrings():
    missing = [f"{path.relative_to(SRC)}:{node.lineno} {name}"
               for path in sorted(SRC.rglob("*.py"))
               for name, node in public_definitions(ast.parse(path.read_text()))
               if ast.get_docstring(node) is None]
    assert not missing, "no docstring: " + ", ".join(missing)
