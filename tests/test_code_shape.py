"""The package's shape limits (issue 26): no function in ``drivesfm/`` longer than
:data:`MAX_FUNCTION_LINES`, and no private name (``_x``) used across modules.

A long function is several steps that want names; a private name imported from another
module is an interface that its owner does not know it has. Both are checked statically
(the source's syntax tree; nothing is imported or run).
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from ast_imports import import_base

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "drivesfm"
MAX_FUNCTION_LINES = 120


def package_of(path: Path) -> str:
    """The dotted package a module's relative imports resolve against."""
    rel = path.relative_to(ROOT)
    parts = rel.parts[:-1] if path.name == "__init__.py" else rel.with_suffix("").parts[:-1]
    return ".".join(parts)


def is_module(name: str) -> bool:
    path = ROOT.joinpath(*name.split("."))
    return (path / "__init__.py").is_file() or path.with_suffix(".py").is_file()


def is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def long_functions(source: str, limit: int = MAX_FUNCTION_LINES) -> list[tuple[str, int]]:
    """(qualified name, lines from ``def`` to its last line) of each function over ``limit`` lines,
    methods and nested functions included."""
    found = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                name = f"{prefix}{child.name}"
                if not isinstance(child, ast.ClassDef) and child.end_lineno - child.lineno + 1 > limit:
                    found.append((name, child.end_lineno - child.lineno + 1))
                visit(child, name + ".")
            else:
                visit(child, prefix)

    visit(ast.parse(source), "")
    return found


def private_uses(source: str, package: str) -> list[str]:
    """Private names this module takes from another drivesfm module: ``from m import _x``, and
    ``m._x`` where ``m`` is a drivesfm module it imported (``package``: where ``.`` resolves)."""
    tree = ast.parse(source)
    found, modules = [], {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = import_base(node, package)
            if not base.startswith("drivesfm"):
                continue
            for alias in node.names:
                if is_private(alias.name) or any(is_private(p) for p in base.split(".")):
                    found.append(f"from {base} import {alias.name} (line {node.lineno})")
                elif is_module(f"{base}.{alias.name}"):
                    modules[alias.asname or alias.name] = f"{base}.{alias.name}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("drivesfm") and alias.asname:
                    modules[alias.asname] = alias.name
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in modules
                and is_private(node.attr)):
            found.append(f"{modules[node.value.id]}.{node.attr} (line {node.lineno})")
    return found


MODULES = sorted(PACKAGE.rglob("*.py"))


def test_the_package_has_modules():
    assert len(MODULES) > 40 and PACKAGE / "road" / "__init__.py" in MODULES


@pytest.mark.parametrize("path", MODULES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_no_function_is_longer_than_the_limit(path):
    long = long_functions(path.read_text())
    assert not long, f"{path.relative_to(ROOT)}: over {MAX_FUNCTION_LINES} lines, split: {long}"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_no_private_name_is_used_across_modules(path):
    uses = private_uses(path.read_text(), package_of(path))
    assert not uses, f"{path.relative_to(ROOT)}: private names of other modules (make them public): {uses}"


def test_the_checks_find_what_they_look_for():
    lines = [f"x = {i}" for i in range(MAX_FUNCTION_LINES)]
    method = "".join(f"        {line}\n" for line in lines)
    source = f"def short():\n    pass\n\n\nclass A:\n    def long(self):\n{method}"
    assert long_functions(source) == [("A.long", MAX_FUNCTION_LINES + 1)]
    edge = "".join(f"    {line}\n" for line in lines[1:])
    assert long_functions(f"def edge():\n{edge}") == []  # exactly the limit
    source = ("from ..matching import _pycolmap_camera, pycolmap_camera\nfrom . import moving\nimport os\n"
              "from drivesfm import road as r\nfrom drivesfm.road import surface\n"
              "moving._x, moving.__doc__, os._exit, self_._y, r._z, surface._nearest_per_cell\n")
    assert private_uses(source, "drivesfm.segmentation") == [
        "from drivesfm.matching import _pycolmap_camera (line 1)", "drivesfm.segmentation.moving._x (line 6)",
        "drivesfm.road._z (line 6)", "drivesfm.road.surface._nearest_per_cell (line 6)"]
