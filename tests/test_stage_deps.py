"""Every library module a stage's result depends on is one of its DVC deps.

DVC re-runs a stage when one of its declared deps changes, so a module missing from
``dvc.yaml`` is a change (a new mapper rule, say) that ``dvc repro`` silently does not
apply. The stage modules' imports are followed through the package (static analysis,
nothing is run); what is found must be declared, be infrastructure that changes no
result, or be listed below with the reason it is only imported incidentally.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest
import yaml

from ast_imports import import_base

ROOT = Path(__file__).resolve().parents[1]

#: Modules that move data or check configs, not results (their inputs are declared).
INFRASTRUCTURE = {
    "drivesfm/__init__.py", "drivesfm/artifacts.py", "drivesfm/io.py", "drivesfm/stage.py",
    "drivesfm/config.py", "drivesfm/params.py", "drivesfm/timing.py", "drivesfm/executor.py",
    "drivesfm/progress.py", "drivesfm/sequence.py",
}
SEGMENTATION_PACKAGE = {"drivesfm/segmentation/__init__.py", "drivesfm/segmentation/graph.py",
                        "drivesfm/segmentation/onnx_model.py", "drivesfm/segmentation/temporal.py",
                        "drivesfm/segmentation/model_source.py", "drivesfm/segmentation/qonnx.py",
                        # model_source fetches with it: the downloaded file's sha256 is checked
                        "drivesfm/datasets/download.py"}
#: stage -> modules it imports without their code deciding its outputs.
INCIDENTAL = {
    # the segmentation package imports its `moving` policy, which imports these
    "segment": {"drivesfm/features.py", "drivesfm/matching.py",
                # model_source imports the downloader; segment only finds the cached model
                # (offline) and checks it against data/segment_model.json, its declared dep
                "drivesfm/datasets/download.py"},
    # it reads the segment config through the package, which imports its `moving` policy
    "segment_model": {"drivesfm/features.py", "drivesfm/matching.py"},
    # `from drivesfm.segmentation import moving` runs the package's __init__
    # ... and checks params.yaml's computed keypoint_sets against the variants (changes no output)
    "moving_keypoints": SEGMENTATION_PACKAGE | {"drivesfm/variants.py", "drivesfm/pairs/__init__.py",
                                                "drivesfm/pairs/window.py", "drivesfm/pairs/revisits.py"},
    # the revisits (pairs.revisits) compute their descriptors with it; pair only checks their keys
    "pair": {"drivesfm/matching.py"},
    # variants.py (labels) validates pair configs
    "evaluate": {"drivesfm/variants.py", "drivesfm/pairs/__init__.py", "drivesfm/pairs/window.py",
                 "drivesfm/pairs/revisits.py", "drivesfm/matching.py"},
    # the refinement package's __init__ imports the height prior (refine_bundle's), which reads road points
    "refine_keypoints": {path.relative_to(ROOT).as_posix() for path in (ROOT / "drivesfm" / "road").glob("*.py")}
    | {"drivesfm/cityscapes.py"},
    # figures and provenance: the results it reports are its declared deps
    "report": SEGMENTATION_PACKAGE | {
        "drivesfm/cityscapes.py", "drivesfm/datasets/__init__.py", "drivesfm/evaluation.py",
        "drivesfm/features.py", "drivesfm/matching.py", "drivesfm/segmentation/moving.py"},
}


def module_file(name: str) -> Path | None:
    path = ROOT.joinpath(*name.split("."))
    if (path / "__init__.py").is_file():
        return path / "__init__.py"
    return path.with_suffix(".py") if path.with_suffix(".py").is_file() else None


def imported_modules(path: Path, package: str) -> set[str]:
    """drivesfm modules (and submodules named in ``from x import y``) that ``path`` imports."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = import_base(node, package)
            if base.startswith("drivesfm"):
                found |= {base} | {f"{base}.{alias.name}" for alias in node.names}
        elif isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names if alias.name.startswith("drivesfm")}
    return {name for name in found if module_file(name) is not None}


#: Run only when conf/ is composed into params.yaml (the ``${drivesfm.inputs:}`` resolver the
#: package registers): what they decide is params.yaml itself, a declared param of each stage.
COMPOSE_TIME = {"drivesfm/composition.py"}


def library_closure(stage_file: Path) -> set[str]:
    """Repository-relative paths of every drivesfm module the stage imports, transitively
    (not through :data:`COMPOSE_TIME`)."""
    seen: set[Path] = set()
    todo = [(stage_file, "stages")]
    while todo:
        path, package = todo.pop()
        for name in imported_modules(path, package):
            file = module_file(name)
            if file.relative_to(ROOT).as_posix() in COMPOSE_TIME:
                continue
            if file not in seen:
                seen.add(file)
                todo.append((file, name if file.name == "__init__.py" else name.rsplit(".", 1)[0]))
    return {p.relative_to(ROOT).as_posix() for p in seen}


STAGES = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_stage_declares_the_library_code_it_runs(stage):
    body = STAGES[stage].get("do", STAGES[stage])
    module = body["cmd"].split()[2]  # python -m stages.<name> ...
    deps = [d if isinstance(d, str) else next(iter(d)) for d in body.get("deps", [])]
    used = library_closure(ROOT / (module.replace(".", "/") + ".py"))
    undeclared = {m for m in used - INFRASTRUCTURE - INCIDENTAL.get(stage, set())
                  if not any(m == d or m.startswith(d.rstrip("/") + "/") for d in deps)}
    assert not undeclared, f"dvc.yaml stage {stage!r}: add to deps (or explain here): {sorted(undeclared)}"


def test_the_closure_sees_relative_imports():
    # map -> drivesfm.mapping -> `from . import sequential`: what was missing before
    assert "drivesfm/mapping/sequential.py" in library_closure(ROOT / "stages" / "map.py")


def import_graph() -> dict[str, set[str]]:
    """Each drivesfm module -> the drivesfm modules it imports anywhere (function bodies too: an import
    hidden in a function is still a circle). ``from . import x`` inside a package is an import of ``x``,
    not of the package's ``__init__`` (Python has initialised the package before any of its modules)."""
    graph = {}
    for path in sorted((ROOT / "drivesfm").rglob("*.py")):
        rel = path.relative_to(ROOT)
        package = ".".join(rel.parts[:-1] if path.name == "__init__.py" else rel.with_suffix("").parts[:-1])
        own = {(ROOT.joinpath(*rel.parts[:i]) / "__init__.py").relative_to(ROOT).as_posix()
               for i in range(1, len(rel.parts))}
        found = {module_file(n).relative_to(ROOT).as_posix() for n in imported_modules(path, package)}
        graph[rel.as_posix()] = found - own - {rel.as_posix()}
    return graph


def import_circles(graph: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(component)

    for v in graph:
        if v not in index:
            visit(v)
    return circles


def test_no_module_imports_the_package_back_in_a_circle():
    circles = import_circles(import_graph())
    assert not circles, f"import circles: {[sorted(c) for c in circles]}"


def test_the_circle_check_finds_circles():
    graph = {"a.py": {"b.py"}, "b.py": {"c.py"}, "c.py": {"a.py"}, "d.py": {"a.py"}}
    assert import_circles(graph) == [{"a.py", "b.py", "c.py"}]
    # config.py (the merging rules every group's owner imports) is a leaf; params.py checks the groups
    assert "drivesfm/config.py" in import_graph()["drivesfm/params.py"]
    assert not import_graph()["drivesfm/config.py"], "config.py imports the package"
