"""The shape of the source: short modules and functions, algorithms named only under bail/algos,
and a new built-in algorithm that joins bail with its module alone."""

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

from bail.algos.registry import names

SRC = Path(__file__).resolve().parents[1] / "src" / "bail"
MAX_MODULE_LINES, MAX_FUNCTION_LINES = 350, 60


def modules():
    return sorted(p for p in SRC.rglob("*.py"))


def long_functions(tree: ast.AST) -> list[tuple[str, int]]:
    """(name, lines) of the functions over MAX_FUNCTION_LINES, less the program builders (``*_program``)
    and the functions inside them, whose closures are the jitted programs."""
    found = []

    def walk(node, inside_program):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                program = inside_program or child.name.endswith("_program")
                lines = child.end_lineno - child.lineno + 1
                if lines > MAX_FUNCTION_LINES and not program:
                    found.append((child.name, lines))
                walk(child, program)
            else:
                walk(child, inside_program)
    walk(tree, False)
    return found


def test_no_module_is_long():
    long = {str(p.relative_to(SRC)): n for p in modules() if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not long, f"modules over {MAX_MODULE_LINES} lines: {long}"


def test_no_function_is_long():
    long = {f"{p.relative_to(SRC)}:{name}": n for p in modules() for name, n in long_functions(ast.parse(p.read_text()))}
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines: {long}"


def test_the_long_function_check_sees_a_long_function():
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    assert long_functions(ast.parse(f"def f():\n{body}\n")) == [("f", MAX_FUNCTION_LINES + 1)]
    assert long_functions(ast.parse(f"def f_program():\n    def step():\n    {body}\n")) == []


def algorithm_names(tree: ast.AST, algorithms: set[str]) -> list[tuple[int, str]]:
    """(line, name) of the string constants that name an algorithm. ``bail`` is also the package's
    and the command's name: it counts where it is compared, an argument of a parameter called algo
    or baseline, or beside another algorithm's name in a collection."""
    parents = {child: node for node in ast.walk(tree) for child in ast.iter_child_nodes(node)}
    found = []
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in algorithms):
            continue
        parent = parents.get(node)
        if node.value != "bail":
            found.append((node.lineno, node.value))
        elif (isinstance(parent, ast.Compare)
              or (isinstance(parent, ast.keyword) and parent.arg in ("algo", "baseline"))
              or (isinstance(parent, (ast.Tuple, ast.List, ast.Set))
                  and any(isinstance(e, ast.Constant) and e.value in algorithms - {"bail"} for e in parent.elts))):
            found.append((node.lineno, node.value))
    return found


def test_no_module_outside_algos_names_an_algorithm():
    algorithms = set(names())
    rules = {"highest", "recent"}  # also the names of two selection rules, which bail.selection defines
    found = {}
    for p in modules():
        rel = p.relative_to(SRC)
        if rel.parts[0] == "algos":
            continue
        allowed = rules if rel.parts[0] == "selection" else set()
        hits = [f"{line} {name!r}" for line, name in algorithm_names(ast.parse(p.read_text()), algorithms)
                if name not in allowed]
        if hits:
            found[str(rel)] = hits
    assert not found, f"algorithm names outside bail/algos: {found}"


def test_the_name_check_sees_names():
    algorithms = {"bail", "bcq"}
    assert algorithm_names(ast.parse('if algo == "bail": pass'), algorithms) == [(1, "bail")]
    assert algorithm_names(ast.parse('x = ("bail", "bcq")'), algorithms) == [(1, "bail"), (1, "bcq")]
    assert algorithm_names(ast.parse('f(algo="bail")'), algorithms) == [(1, "bail")]
    assert algorithm_names(ast.parse('Parser(prog="bail")'), algorithms) == []


TOY = '''"""A toy algorithm: the mean action of the batch, whatever the state."""

from dataclasses import dataclass

import numpy as np

from bail.algos.registry import Algorithm, register
from bail.nets import Policy


@dataclass(frozen=True)
class ConstConfig:
    """Settings of the toy.

    Attributes:
        scale: the factor of the mean action
    """

    scale: float = 1.0


register(Algorithm("const", "Mean action", (("const", ConstConfig),), lambda *a: None, Policy))
'''


def test_a_new_builtin_algorithm_is_its_module_alone(tmp_path):
    copy = tmp_path / "src" / "bail"
    shutil.copytree(SRC, copy, ignore=shutil.ignore_patterns("__pycache__", "datasets"))
    (copy / "algos" / "const.py").write_text(TOY)
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "src")}
    code = ("import bail, bail.algos.registry as r; from bail.cli import main; "
            f"assert bail.__file__.startswith({str(copy)!r}), bail.__file__; "
            "print(r.names()); main(['train', '--help'])")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "'const'" in out.stdout.splitlines()[0]
    assert "--const.scale SCALE" in out.stdout and "[const] settings (--algo const)" in out.stdout
