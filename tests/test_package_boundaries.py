"""The dependencies point one way (README, docs/interfaces.md): ``mbhi -> labeling_ui -> server -> core, envs``,
and the measurement (``benchmarks/``) and the test tooling (``tests/``) sit beside the product, not in it.

Every import of every module of a package is read from its syntax tree (those inside functions too), so a
lazy import counts as much as one at the top.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PRODUCT = ("core", "envs", "server", "labeling_ui")
MEASUREMENT = ("benchmarks", "tests")
FORBIDDEN = {
    "core": {"server", "labeling_ui", "mbhi", *MEASUREMENT},
    "envs": {"server", "labeling_ui", "mbhi", *MEASUREMENT},
    "server": {"labeling_ui", "mbhi", *MEASUREMENT},
    "labeling_ui": {"mbhi", *MEASUREMENT},
}


def imported_modules(tree: ast.AST) -> list[tuple[int, str, bool]]:
    """``(line, module, at the top)`` for every absolute import in ``tree``, and every module named by a
    string to ``importlib.import_module``; at the top means outside any function."""
    inside_functions = {
        id(node) for function in ast.walk(tree) if isinstance(function, (ast.FunctionDef, ast.AsyncFunctionDef))
        for node in ast.walk(function) if node is not function
    }
    found = []
    for node in ast.walk(tree):
        top = id(node) not in inside_functions
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name, top) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module, top))
        elif (
            isinstance(node, ast.Call) and isinstance(node.func, (ast.Attribute, ast.Name))
            and getattr(node.func, "attr", getattr(node.func, "id", None)) == "import_module"
            and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
        ):
            found.append((node.lineno, node.args[0].value, top))
    return sorted(found)


def package_imports(package: str) -> list[tuple[str, int, str, bool]]:
    """``(file, line, module, at the top)`` for every import in every module of ``package``."""
    rows = []
    for path in sorted((ROOT / package).rglob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        rows += [(str(path.relative_to(ROOT)), line, module, top) for line, module, top in imported_modules(tree)]
    return rows


@pytest.mark.parametrize("package", PRODUCT)
def test_a_product_package_imports_only_what_lies_below_it(package):
    wrong = [
        f"{path}:{line} imports {module}" for path, line, module, _ in package_imports(package)
        if module.split(".")[0] in FORBIDDEN[package]
    ]
    assert wrong == []


def test_mbhi_imports_the_measurement_only_when_a_command_asks_for_it():
    """``mbhi bench`` reaches ``benchmarks/`` at run time; importing the command line loads none of it."""
    rows = [row for row in package_imports("mbhi") if row[2].split(".")[0] in MEASUREMENT]
    assert any(module.startswith("benchmarks.") for _, _, module, _ in rows)  # the bench command does reach it
    assert [f"{path}:{line} imports {module}" for path, line, module, top in rows if top or module.startswith("tests")] == []


def test_the_reader_finds_imports_inside_functions_and_by_name():
    tree = ast.parse(
        "import os\nfrom benchmarks import server\n"
        "def f():\n    from tests.support import browser\n    importlib.import_module('benchmarks.envs')\n"
        "from .sibling import x\n"
    )
    assert imported_modules(tree) == [
        (1, "os", True), (2, "benchmarks", True), (4, "tests.support", False), (5, "benchmarks.envs", False),
    ]
