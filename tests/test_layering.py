"""The package's layering, read from the source with ``ast`` (``docs/architecture.md``): every
module imports, none is over the size limit, imports form no cycle, each room imports only the
rooms below it (core → data → training → studies → benchmarks), the core and the data room never
load Lightning, no module takes another's private names, and backbones and tasks depend only on
their base classes, the shared layers and their registries.

Every ``import`` counts, at module level or inside a function: a lazy import is still a
dependency. An import of ``pkg.sub`` is an edge to ``pkg.sub`` only (not to ``pkg``'s
``__init__``, which Python runs first but which only gathers names). There are no exemptions:
a module that breaks a rule is fixed (split, or its import moved), not listed here.
"""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
import tomllib
from functools import cache
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[1]
#: No module is longer than this (the issue asks for about 500 lines).
MAX_LINES = 550
#: The rooms, lowest first; a module imports only modules of its own room or of rooms before it.
#: ``core`` is every module of ``lemurs/`` not in another room, with the tasks and backbones.
ROOMS = ("core", "data", "training", "studies", "benchmarks", "cli")
ROOM_PACKAGES = {
    "lemurs.data": "data",
    "lemurs.training": "training",
    "lemurs.studies": "studies",
    "lemurs.benchmarks": "benchmarks",
    "lemurs.bench": "benchmarks",
    "lemurs.cli": "cli",
}
#: Rooms that must stay importable without Lightning (``lemurs generate``, the tasks, a
#: deployed policy).
LIGHTNING_FREE = ("core", "data")
LIGHTNING = {"lightning", "pytorch_lightning", "lightning_fabric"}
#: What a backbone or task module may import from the package (besides torch and friends).
BACKBONE_ALLOWED = {"lemurs.backbones.base", "lemurs.backbones.registry", "lemurs.backbones.layers", "lemurs.registry"}
TASK_ALLOWED = {"lemurs.tasks.base", "lemurs.tasks.graphs", "lemurs.tasks.swapping", "lemurs.tasks.registry", "lemurs.registry"}


def room(name: str) -> str:
    """The room of module ``name``."""
    for package, found in ROOM_PACKAGES.items():
        if name == package or name.startswith(package + "."):
            return found
    return "core"


@cache
def modules() -> dict[str, Path]:
    """Every module of the installed package, by dotted name (``package-dir`` of pyproject.toml)."""
    config = tomllib.loads((REPOSITORY / "pyproject.toml").read_text())
    found: dict[str, Path] = {}
    for package, folder in config["tool"]["setuptools"]["package-dir"].items():
        for path in sorted((REPOSITORY / folder).rglob("*.py")):
            parts = list(path.relative_to(REPOSITORY / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join([package, *parts])] = path
    return found


def _resolve(node: ast.ImportFrom, package: str) -> str:
    if not node.level:
        return node.module or ""
    parts = package.split(".")
    return ".".join(parts[: len(parts) - node.level + 1] + ([node.module] if node.module else []))


@cache
def imports(name: str) -> tuple[frozenset[str], frozenset[str]]:
    """``(package modules, top-level external packages)`` that module ``name`` imports."""
    known, path = modules(), modules()[name]
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    internal, external = set(), set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            source = _resolve(node, package)
            targets = [f"{source}.{alias.name}" if f"{source}.{alias.name}" in known else source for alias in node.names]
        else:
            continue
        for target in targets:
            if target.split(".")[0] != "lemurs":
                external.add(target.split(".")[0])
                continue
            while target not in known and "." in target:
                target = target.rpartition(".")[0]
            if target != name:
                internal.add(target)
    return frozenset(internal), frozenset(external)


def private_imports(name: str) -> list[str]:
    """``from M import _name`` lines of module ``name`` that take a private name of another package module."""
    path = modules()[name]
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            source = _resolve(node, package)
            private = [a.name for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]
            if source.split(".")[0] == "lemurs" and source != name and private:
                found.append(f"from {source} import {', '.join(private)}")
    return found


def reachable(name: str) -> set[str]:
    """Every package module that importing ``name`` imports, directly or not."""
    seen, todo = set(), [name]
    while todo:
        for target in imports(todo.pop())[0]:
            if target not in seen:
                seen.add(target)
                todo.append(target)
    return seen


def import_cycles() -> list[set[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    graph = {name: imports(name)[0] for name in modules()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[set[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for target in graph[node]:
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = set()
            while True:
                member = stack.pop()
                component.add(member)
                if member == node:
                    break
            if len(component) > 1:
                cycles.append(component)

    for name in graph:
        if name not in index:
            visit(name)
    return cycles


def registered_modules(package: str, decorator: str) -> list[str]:
    return [name for name, path in modules().items() if name.startswith(package + ".") and decorator in path.read_text()]


# -- the helpers see what they should ------------------------------------------------------


def test_the_graph_is_read_from_the_source():
    assert {"lemurs.head", "lemurs.backbones.mlp", "lemurs.tasks.flocking", "lemurs.training.module"} <= set(modules())
    head_imports, head_external = imports("lemurs.head")
    assert {"lemurs.backbones", "lemurs.operators", "lemurs.tasks"} <= head_imports and "torch" in head_external
    assert imports("lemurs.backbones.mlp")[0] == {"lemurs.backbones.layers", "lemurs.backbones.registry"}
    assert "lightning" in imports("lemurs.training.module")[1]
    assert "lemurs.training.closed_loop" in reachable("lemurs.training")
    assert [room(n) for n in ("lemurs.head", "lemurs.tasks.flocking", "lemurs.data.cache", "lemurs.training", "lemurs.studies.sweep.plan", "lemurs.bench")] == [
        "core", "core", "data", "training", "studies", "benchmarks"
    ]


def test_every_package_folder_is_installed():
    """pyproject.toml's package list names every folder of the package (else it is not installed)."""
    config = tomllib.loads((REPOSITORY / "pyproject.toml").read_text())
    packages = {name for name, path in modules().items() if path.name == "__init__.py"}
    assert packages == set(config["tool"]["setuptools"]["packages"])


def test_a_cycle_is_found(monkeypatch, tmp_path):
    """The cycle finder on a made-up package: a → b → c → a, and d on its own."""
    (tmp_path / "a.py").write_text("from lemurs.b import x\n")
    (tmp_path / "b.py").write_text("def f():\n    import lemurs.c\n")
    (tmp_path / "c.py").write_text("from . import a\n")
    (tmp_path / "d.py").write_text("import lemurs.a\nfrom lemurs.b import _hidden, shown, __version__\n")
    made_up = {f"lemurs.{name}": tmp_path / f"{name}.py" for name in "abcd"}
    monkeypatch.setattr(sys.modules[__name__], "modules", lambda: made_up)
    imports.cache_clear()
    try:
        assert import_cycles() == [{"lemurs.a", "lemurs.b", "lemurs.c"}]
        assert private_imports("lemurs.d") == ["from lemurs.b import _hidden"]
        assert private_imports("lemurs.a") == []
    finally:
        imports.cache_clear()


# -- the rules -------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(name for name in modules() if not name.endswith(".__main__")))
def test_every_module_imports(name):
    importlib.import_module(name)


def test_no_module_is_longer_than_the_limit():
    lengths = {name: len(path.read_text().splitlines()) for name, path in modules().items()}
    assert {name: lines for name, lines in lengths.items() if lines > MAX_LINES} == {}


def test_there_are_no_import_cycles():
    assert import_cycles() == []


def test_each_room_imports_only_itself_and_the_rooms_below():
    """The core never imports data, training or studies; training never imports studies; ..."""
    upward = sorted(
        f"{name} ({room(name)}) -> {target} ({room(target)})"
        for name in modules()
        for target in imports(name)[0]
        if ROOMS.index(room(target)) > ROOMS.index(room(name))
    )
    assert upward == []


def test_the_core_and_the_data_room_never_import_lightning():
    for name in modules():
        if room(name) in LIGHTNING_FREE:
            assert imports(name)[1] & LIGHTNING == set(), name


def test_importing_the_core_and_the_data_room_loads_neither_lightning_nor_the_rooms_above():
    names = sorted(name for name in modules() if room(name) in LIGHTNING_FREE)
    code = (
        "import importlib, sys\n"
        "for name in sys.argv[1:]: importlib.import_module(name)\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in {'lightning', 'pytorch_lightning'} "
        "or m.startswith(('lemurs.training', 'lemurs.studies', 'lemurs.benchmarks'))))\n"
    )
    result = subprocess.run([sys.executable, "-c", code, *names], capture_output=True, text=True, timeout=300, check=True)
    assert result.stdout.strip() == "[]"


def test_no_module_imports_another_modules_private_names():
    assert {name: found for name in modules() if (found := private_imports(name))} == {}


def test_backbones_depend_only_on_their_base_the_shared_layers_and_the_registry():
    backbones = registered_modules("lemurs.backbones", "@register_backbone(")
    assert len(backbones) >= 6
    for name in backbones:
        assert imports(name)[0] <= BACKBONE_ALLOWED, name
    for name in BACKBONE_ALLOWED - {"lemurs.registry"}:  # and those import no backbone either
        assert imports(name)[0] <= BACKBONE_ALLOWED, name


def test_tasks_depend_only_on_their_base_classes_and_the_registry():
    tasks = registered_modules("lemurs.tasks", "@register_task(")
    assert len(tasks) >= 3
    for name in tasks:
        assert imports(name)[0] <= TASK_ALLOWED, name
    for name in TASK_ALLOWED - {"lemurs.registry"}:
        assert imports(name)[0] <= TASK_ALLOWED, name


def test_the_package_imports_every_built_in_module_that_registers_itself():
    for package, decorator in (("lemurs.backbones", "@register_backbone("), ("lemurs.tasks", "@register_task(")):
        assert set(registered_modules(package, decorator)) <= imports(package)[0], package


def test_registration_does_not_depend_on_import_order():
    """Each built-in module imported first, in a fresh interpreter, gives the same registries."""
    names = registered_modules("lemurs.backbones", "@register_backbone(") + registered_modules("lemurs.tasks", "@register_task(")
    code = (
        "import importlib, sys\n"
        "for name in sys.argv[1:]: importlib.import_module(name)\n"
        "from lemurs.backbones import list_backbones\nfrom lemurs.tasks import list_tasks\n"
        "print(list_backbones(), list_tasks())\n"
    )
    outputs = {
        subprocess.run([sys.executable, "-c", code, *order], capture_output=True, text=True, timeout=120, check=True).stdout
        for order in (names, names[::-1])
    }
    assert len(outputs) == 1
    from lemurs.backbones import list_backbones
    from lemurs.tasks import list_tasks

    assert outputs.pop().strip() == f"{list_backbones()} {list_tasks()}"
