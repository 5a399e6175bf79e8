"""The package's layout: every module imports, none is much over 500 lines, the core never
reaches into the studies, imports form no circle, and no module takes another's private names."""

from __future__ import annotations

import ast
import importlib
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import lemurs

REPOSITORY = Path(__file__).resolve().parents[1]
ROOMS = {"lemurs": REPOSITORY / "lemurs", "lemurs.tasks": REPOSITORY / "tasks", "lemurs.backbones": REPOSITORY / "backbones"}
MAX_LINES = 550
#: Modules over the limit that are being split; each must still be over it (else drop it here).
AWAITING_SPLIT = {"lemurs.training", "lemurs.data", "lemurs.tasks.common"}
#: Known, in rooms being restructured: (importer, imported) edges left out of the circle check,
#: and modules still importing another's private names. Each must still be there (else drop it).
KNOWN_CIRCLE_EDGES = {("lemurs.data", "lemurs.cache")}  # generate_main's cache line; cache reads data's names
KNOWN_PRIVATE_IMPORTS = {"lemurs.tasks.distances"}  # the task room's pair helpers of tasks.common
CORE = ("head", "energy", "neighbourhood", "operators", "registry", "deploy", "checkpoints", "losses")
STUDIES = "lemurs.studies"


def module_files() -> dict[str, Path]:
    """Every module of the installed package (its three folders), by dotted name."""
    files: dict[str, Path] = {}
    for package, folder in ROOMS.items():
        for path in sorted(folder.rglob("*.py")):
            if package == "lemurs" and path.relative_to(folder).parts[0] in ("tasks", "backbones"):
                continue
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            files[".".join([package, *parts])] = path
    return files


def imported_names(path: Path, top_level_only: bool) -> list[tuple[str, list[str]]]:
    """``(module, names)`` of every ``import`` / ``from ... import`` of a file (module level only, or all)."""
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    found = []
    for node in nodes:
        if isinstance(node, ast.Import):
            found += [(alias.name, []) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.module, [alias.name for alias in node.names]))
    return found


def test_the_walk_finds_the_rooms() -> None:
    names = set(module_files())
    assert {"lemurs.head", "lemurs.studies.sweep.spec", "lemurs.studies.evaluate", "lemurs.tasks.flocking"} <= names
    walked = {m.name for m in pkgutil.walk_packages(lemurs.__path__, "lemurs.")}
    assert {name for name in names if name.count(".") and not name.startswith(("lemurs.tasks", "lemurs.backbones"))} <= walked


@pytest.mark.parametrize("name", sorted(module_files()))
def test_every_module_imports(name: str) -> None:
    importlib.import_module(name)


def test_no_module_is_much_over_500_lines() -> None:
    lengths = {name: len(path.read_text().splitlines()) for name, path in module_files().items()}
    too_long = {name: lines for name, lines in lengths.items() if lines > MAX_LINES and name not in AWAITING_SPLIT}
    assert too_long == {}
    split_already = sorted(name for name in AWAITING_SPLIT if lengths[name] <= MAX_LINES)
    assert split_already == [], "remove these from AWAITING_SPLIT: they are within the limit now"


def test_the_core_never_imports_the_studies() -> None:
    files = module_files()
    for name in CORE:
        for module, _ in imported_names(files[f"lemurs.{name}"], top_level_only=False):
            assert not module.startswith(STUDIES), f"lemurs.{name} imports {module}"
    code = "import sys\n" + "".join(f"import lemurs.{name}\n" for name in CORE)
    code += f"print(sorted(m for m in sys.modules if m.startswith({STUDIES!r})))\n"
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert loaded == "[]"


def test_imports_form_no_circle() -> None:
    """No circle, counting the imports inside functions too (evaluate once imported the scalability
    study inside its command line, which imported evaluate)."""
    files = module_files()
    graph = {
        name: {module for module, _ in imported_names(path, top_level_only=False) if module in files and module != name}
        for name, path in files.items()
    }
    for name, path in files.items():  # `from lemurs.studies import metric_table` imports a module too
        for module, names in imported_names(path, top_level_only=False):
            graph[name] |= {f"{module}.{n}" for n in names if f"{module}.{n}" in files}
    # a package's __init__ re-exporting its modules is not a circle with them
    graph = {name: {m for m in targets if not name.startswith(m + ".")} for name, targets in graph.items()}
    for importer, imported in KNOWN_CIRCLE_EDGES:
        assert imported in graph[importer], f"drop {importer} -> {imported} from KNOWN_CIRCLE_EDGES"
        graph[importer].discard(imported)
    circles = []

    def visit(name: str, path: list[str], state: dict[str, int]) -> None:
        state[name] = 1
        for target in sorted(graph[name]):
            if state.get(target) == 1:
                circles.append(path[path.index(target):] + [target] if target in path else [name, target])
            elif state.get(target) is None:
                visit(target, path + [target], state)
        state[name] = 2

    state: dict[str, int] = {}
    for name in sorted(graph):
        if name not in state:
            visit(name, [name], state)
    assert circles == []


def test_no_module_imports_another_modules_private_names() -> None:
    files = module_files()
    private: dict[str, list[str]] = {}
    for name, path in files.items():
        for module, names in imported_names(path, top_level_only=False):
            if module.startswith("lemurs") and any(n.startswith("_") and not n.startswith("__") for n in names):
                private.setdefault(name, []).append(f"from {module} import {', '.join(names)}")
    assert KNOWN_PRIVATE_IMPORTS <= set(private), "drop the modules that no longer do from KNOWN_PRIVATE_IMPORTS"
    assert {name: lines for name, lines in private.items() if name not in KNOWN_PRIVATE_IMPORTS} == {}
