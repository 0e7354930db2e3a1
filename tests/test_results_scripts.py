"""The scripts kept under results/ use the project's public interfaces only: none imports, reads or patches a
name that starts with an underscore and that a project module defines, so the next refactor of a private
helper cannot break one silently (a script that needs one either gets a public helper in ``benchmarks/`` or
is retired, its conclusion in docs/decisions.md)."""

from __future__ import annotations

import ast
import importlib
import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PROJECT = ("core", "envs", "server", "labeling_ui", "mbhi", "benchmarks", "migrations")


def private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def defined_private_names(tree: ast.AST) -> set[str]:
    """Every private name ``tree`` defines: functions, classes, methods, module and class attributes, and
    attributes set on ``self``."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign, ast.AugAssign)):
            for target in node.targets if isinstance(node, ast.Assign) else [node.target]:
                for leaf in ast.walk(target):
                    if isinstance(leaf, ast.Name):
                        names.add(leaf.id)
                    elif isinstance(leaf, ast.Attribute) and isinstance(leaf.value, ast.Name) and leaf.value.id == "self":
                        names.add(leaf.attr)
    return {name for name in names if private(name)}


def project_private_names() -> set[str]:
    names: set[str] = set()
    for package in PROJECT:
        for path in (ROOT / package).rglob("*.py"):
            names |= defined_private_names(ast.parse(path.read_text(), filename=str(path)))
    return names


def private_uses(tree: ast.AST, project_names: set[str]) -> list[tuple[int, str]]:
    """``(line, what)`` for each use in ``tree`` of a project's private name: imported from a project
    module, read or set as an attribute of anything but the script's own ``self``, or named to
    ``getattr``/``setattr``/``hasattr``."""
    uses = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in PROJECT:
            uses += [(node.lineno, f"from {node.module} import {a.name}") for a in node.names if private(a.name)]
        elif isinstance(node, ast.Import):
            uses += [(node.lineno, f"import {a.name}") for a in node.names
                     if a.name.split(".")[0] in PROJECT and any(private(part) for part in a.name.split("."))]
        elif (
            isinstance(node, ast.Attribute) and node.attr in project_names
            and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"))
        ):
            uses.append((node.lineno, f".{node.attr}"))
        elif (
            isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("getattr", "setattr", "hasattr")
            and len(node.args) > 1 and isinstance(node.args[1], ast.Constant) and node.args[1].value in project_names
        ):
            uses.append((node.lineno, f"{node.func.id}(..., {node.args[1].value!r})"))
    return sorted(uses)


def test_no_script_under_results_uses_a_private_name_of_the_project():
    names = project_private_names()
    found = []
    for path in sorted((ROOT / "results").rglob("*.py")):
        uses = private_uses(ast.parse(path.read_text(), filename=str(path)), names)
        found += [f"{path.relative_to(ROOT)}:{line}: {what}" for line, what in uses]
    assert found == []


def is_submodule(package, name: str) -> bool:
    """Whether ``from package import name`` names a submodule of ``package`` (a module has none)."""
    return hasattr(package, "__path__") and importlib.util.find_spec(f"{package.__name__}.{name}") is not None


def unresolved_imports(tree: ast.AST) -> list[tuple[int, str]]:
    """``(line, what)`` for each import of a project module, or of a name from one, that does not resolve
    today: a module moved or a name renamed under the script."""
    missing = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in PROJECT:
            try:
                module = importlib.import_module(node.module)
            except ImportError:
                missing.append((node.lineno, f"from {node.module}"))
                continue
            missing += [(node.lineno, f"from {node.module} import {a.name}") for a in node.names
                        if not hasattr(module, a.name) and not is_submodule(module, a.name)]
        elif isinstance(node, ast.Import):
            for alias in (a for a in node.names if a.name.split(".")[0] in PROJECT):
                try:
                    importlib.import_module(alias.name)
                except ImportError:
                    missing.append((node.lineno, f"import {alias.name}"))
    return sorted(missing)


def test_every_project_import_of_a_script_under_results_resolves():
    found = []
    for path in sorted((ROOT / "results").rglob("*.py")):
        missing = unresolved_imports(ast.parse(path.read_text(), filename=str(path)))
        found += [f"{path.relative_to(ROOT)}:{line}: {what}" for line, what in missing]
    assert found == []


def test_an_import_of_a_moved_module_or_a_renamed_name_is_unresolved():
    script = ast.parse(
        "from server.serve import start_cli_server\nfrom benchmarks.cli_server import start_cli_server, gone\n"
        "import labeling_ui.screenshots\nfrom core import config\nimport numpy\n"
    )
    assert unresolved_imports(script) == [
        (1, "from server.serve"), (2, "from benchmarks.cli_server import gone"), (3, "import labeling_ui.screenshots"),
    ]


def test_the_reader_sees_imports_attributes_and_names_given_as_strings():
    project = defined_private_names(ast.parse(
        "def _helper(): pass\nclass Stepper:\n    def __init__(self):\n        self._agent = 1\n_CACHE = {}\n"
    ))
    assert project == {"_helper", "_agent", "_CACHE"}
    script = ast.parse(
        "from benchmarks.training import _helper, Stepper\nimport torch._inductor\n"
        "s = Stepper()\ns._agent\nsetattr(s, '_agent', 2)\nclass Own:\n    def f(self):\n        return self._agent\n"
        "from numpy import _private\ntorch._inductor.config\n"
    )
    assert private_uses(script, project) == [
        (1, "from benchmarks.training import _helper"), (4, "._agent"), (5, "setattr(..., '_agent')"),
    ]
