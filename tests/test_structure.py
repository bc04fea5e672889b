"""The project's import graph has no circle, and the layers of ``diagrams/`` import only downwards.

Every ``import`` / ``from ... import`` of a project module is read from the source with ``ast`` (at any
depth: an import inside a function counts as much as one at the top), so a circle cannot be hidden by a
function-level import.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("systems", "diagrams", "scripts")
# diagrams/ layers, lowest first: a module may import its own layer and the layers before it
LAYERS = (("diagrams.errors", "diagrams.config", "diagrams.cli"), ("diagrams.wiring",), ("diagrams.results",),
          ("diagrams.run",), ("diagrams.studies", "diagrams.analysis"))
MAX_FUNCTION_LINES = 80


def _modules() -> dict[str, Path]:
    modules = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            modules[name.removesuffix(".__init__")] = path
    return modules


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def import_graph() -> dict[str, set[str]]:
    """module -> the project modules it imports (any depth of the syntax tree)."""
    modules = _modules()
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(parts + ([base] if base else []))
                targets = [base] + [f"{base}.{alias.name}" for alias in node.names]
            else:
                continue
            for target in targets:
                resolved = _resolve(target, modules)
                if resolved and resolved != name:
                    graph[name].add(resolved)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1:
                        found.append(sorted(component))
            elif child not in index:
                index[child] = low[child] = len(index)
                stack.append(child)
                on_stack.add(child)
                work.append((child, iter(sorted(graph[child]))))
            elif child in on_stack:
                low[node] = min(low[node], index[child])
    return found


def _layer(module: str) -> int | None:
    for level, prefixes in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return level
    return None


def test_the_cycle_finder_finds_a_planted_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert cycles(graph) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_in_the_project():
    graph = import_graph()
    assert len(graph) > 40, "the walk found the project's modules"
    assert cycles(graph) == []


def test_diagrams_layers_import_only_downwards():
    wrong = []
    for module, imports in import_graph().items():
        level = _layer(module)
        if level is None:
            continue
        for target in imports:
            target_level = _layer(target)
            if target_level is not None and target_level > level:
                wrong.append(f"{module} -> {target}")
    assert wrong == []


def test_planted_upward_import_is_caught():
    assert _layer("diagrams.results.figures") < _layer("diagrams.run.simulate")
    assert _layer("diagrams.config") == 0 and _layer("systems.arm") is None


@pytest.mark.parametrize("package", ("systems", "diagrams", "scripts"))
def test_functions_fit_on_a_screen(package):
    long = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                span = node.end_lineno - node.lineno + 1
                if span > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({span} lines)")
    assert long == []


OUTPUT_FOLDER_NAMES = ("build", "dist", "out")   # ignored by GitHub's Python .gitignore, skipped by Ruff's default exclude


def _output_named_folders(root: Path) -> list[str]:
    return sorted(str(path.relative_to(root)) for package in PACKAGES for path in (root / package).rglob("*")
                  if path.is_dir() and path.name in OUTPUT_FOLDER_NAMES)


def test_no_package_folder_is_named_like_build_output():
    assert _output_named_folders(ROOT) == []


def test_a_planted_build_folder_is_caught(tmp_path):
    (tmp_path / "diagrams" / "build").mkdir(parents=True)
    (tmp_path / "systems" / "dist").mkdir(parents=True)
    (tmp_path / "scripts").mkdir()
    assert _output_named_folders(tmp_path) == ["diagrams/build", "systems/dist"]


MAX_MODULE_LINES = 500


def _long_modules(root: Path) -> list[str]:
    return sorted(f"{path.relative_to(root)} ({n} lines)" for package in PACKAGES
                  for path in (root / package).rglob("*.py")
                  if (n := len(path.read_text(encoding="utf-8").splitlines())) > MAX_MODULE_LINES)


def test_modules_stay_under_500_lines():
    """Split by concern past 500 lines (tests/ excepted): a module a reader can hold at once."""
    assert _long_modules(ROOT) == []


def test_a_planted_long_module_is_caught(tmp_path):
    (tmp_path / "systems").mkdir()
    (tmp_path / "systems" / "big.py").write_text("x = 1\n" * (MAX_MODULE_LINES + 1))
    (tmp_path / "systems" / "small.py").write_text("x = 1\n" * MAX_MODULE_LINES)
    assert _long_modules(tmp_path) == [f"systems/big.py ({MAX_MODULE_LINES + 1} lines)"]
