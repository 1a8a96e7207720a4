"""What the AST-based checks (test_stage_deps, test_code_shape) share: where an import points."""
from __future__ import annotations

import ast


def import_base(node: ast.ImportFrom, package: str) -> str:
    """The absolute module a ``from ... import`` names, relative levels resolved against ``package``."""
    if not node.level:
        return node.module or ""
    parts = package.split(".")
    return ".".join(parts[:len(parts) - (node.level - 1)] + ([node.module] if node.module else []))
