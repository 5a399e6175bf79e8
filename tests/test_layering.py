"""The package's layering, read from the source with ``ast``: module sizes, no import cycles,
a core that never imports training or Lightning, and backbones and tasks that depend only on
their base classes, the shared layers and their registries (``docs/architecture.md``).

Every ``import`` counts, at module level or inside a function: a lazy import is still a
dependency. An import of ``pkg.sub`` is an edge to ``pkg.sub`` only (not to ``pkg``'s
``__init__``, which Python runs first but which only gathers names).
"""

from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
from functools import cache
from pathlib import Path

REPOSITORY = Path(__file__).resolve().parents[1]
#: No module is longer than this (the issue asks for about 500 lines).
MAX_LINES = 550
#: Modules of the studies room still being split (``lemurs.sweep`` into a package, the
#: evaluation apart from the scalability study). Exempt only while they exist and break the
#: rule; one that no longer does must leave these lists.
PENDING_SPLIT = {"lemurs.sweep", "lemurs.evaluate"}
PENDING_CYCLES = [{"lemurs.evaluate", "lemurs.scalability"}]
#: The core: the policy and what it needs, its deployment, checkpoints and losses.
CORE = (
    "lemurs.head",
    "lemurs.energy",
    "lemurs.neighbourhood",
    "lemurs.operators",
    "lemurs.registry",
    "lemurs.deploy",
    "lemurs.checkpoints",
    "lemurs.losses",
    "lemurs.files",
)
#: Rooms that must stay importable without Lightning (``lemurs generate``, the tasks, a
#: deployed policy), besides the core.
LIGHTNING_FREE = ("lemurs", "lemurs.backbones", "lemurs.tasks", "lemurs.data")
LIGHTNING = {"lightning", "pytorch_lightning", "lightning_fabric"}
#: What a backbone or task module may import from the package (besides torch and friends).
BACKBONE_ALLOWED = {"lemurs.backbones.base", "lemurs.backbones.registry", "lemurs.backbones.layers", "lemurs.registry"}
TASK_ALLOWED = {"lemurs.tasks.base", "lemurs.tasks.graphs", "lemurs.tasks.swapping", "lemurs.tasks.registry", "lemurs.registry"}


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
            if node.level:
                parts = package.split(".")
                source = ".".join(parts[: len(parts) - node.level + 1] + ([node.module] if node.module else []))
            else:
                source = node.module or ""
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


def test_a_cycle_is_found(monkeypatch, tmp_path):
    """The cycle finder on a made-up package: a → b → c → a, and d on its own."""
    (tmp_path / "a.py").write_text("from lemurs.b import x\n")
    (tmp_path / "b.py").write_text("def f():\n    import lemurs.c\n")
    (tmp_path / "c.py").write_text("from . import a\n")
    (tmp_path / "d.py").write_text("import lemurs.a\n")
    made_up = {f"lemurs.{name}": tmp_path / f"{name}.py" for name in "abcd"}
    monkeypatch.setattr(sys.modules[__name__], "modules", lambda: made_up)
    imports.cache_clear()
    try:
        assert import_cycles() == [{"lemurs.a", "lemurs.b", "lemurs.c"}]
    finally:
        imports.cache_clear()


# -- the rules -------------------------------------------------------------------------------


def test_no_module_is_longer_than_the_limit():
    lengths = {name: len(path.read_text().splitlines()) for name, path in modules().items()}
    too_long = {name: lines for name, lines in lengths.items() if lines > MAX_LINES and name not in PENDING_SPLIT}
    assert too_long == {}
    settled = {name for name in PENDING_SPLIT if name in lengths and lengths[name] <= MAX_LINES}
    assert settled == set(), "split: remove these from PENDING_SPLIT"


def test_there_are_no_import_cycles():
    cycles = import_cycles()
    assert [cycle for cycle in cycles if cycle not in PENDING_CYCLES] == []
    settled = [cycle for cycle in PENDING_CYCLES if cycle not in cycles and cycle <= set(modules())]
    assert settled == [], "no longer a cycle: remove it from PENDING_CYCLES"


def test_the_core_never_imports_training_or_lightning():
    for name in CORE:
        assert name in modules()
        reached = reachable(name) | {name}
        assert [module for module in reached if module.startswith("lemurs.training")] == [], name
        assert {external for module in reached for external in imports(module)[1]} & LIGHTNING == set(), name


def test_data_tasks_and_backbones_never_import_lightning():
    for room in LIGHTNING_FREE:
        members = {room} if room == "lemurs" else {name for name in modules() if name == room or name.startswith(room + ".")}
        reached = {module for member in members for module in reachable(member) | {member}}
        assert [module for module in reached if module.startswith("lemurs.training")] == [], room
        assert {external for module in reached for external in imports(module)[1]} & LIGHTNING == set(), room


def test_importing_the_lightning_free_rooms_does_not_load_lightning():
    code = (
        "import sys, lemurs, lemurs.data, lemurs.checkpoints, lemurs.deploy, lemurs.losses; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in {'lightning', 'pytorch_lightning'}))"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert result.stdout.strip() == "[]"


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
