"""``docs/adding-a-backbone.md`` runs as written.

The guide's Python blocks are executed in order, with the example's names (``my_encoder``,
``deep_sets``, ``my_package``) replaced by test-only ones that are unregistered afterwards;
the registry-wide backbone tests are run on the example; its YAML config goes through the
CLI; and the entry-point path is exercised with a real ``*.dist-info`` on ``sys.path``.
"""

from __future__ import annotations

import importlib
import re
import sys
import tomllib
import types
from pathlib import Path

import pytest
import torch
import yaml

import test_backbones as registry_tests
from guides import blocks as guide_blocks
from lemurs.backbones import BACKBONES, backbone_class, create_backbone, list_backbones
from lemurs.cli import list_main
from lemurs.head import create_policy

GUIDE = Path(__file__).resolve().parents[1] / "docs" / "adding-a-backbone.md"
NAME, ALIAS, PACKAGE = "guide_example_encoder", "guide_example_alias", "guide_example_package"


def blocks(language: str) -> list[str]:
    """The guide's fenced code blocks of one language, in order."""
    return guide_blocks(GUIDE.name, language)


def renamed(code: str, name: str = NAME) -> str:
    """The guide's code with the example's names replaced by test-only ones."""
    return code.replace("my_package", PACKAGE).replace("my_encoder", name).replace("deep_sets", ALIAS)


def forget(name: str, *modules: str) -> None:
    if name in BACKBONES:
        BACKBONES.unregister(name)
    for module in modules:
        sys.modules.pop(module, None)


@pytest.fixture
def example():
    """The guide's backbone file, imported as ``lemurs.backbones.<test name>``."""
    module_name = f"lemurs.backbones.{NAME}"
    assert NAME not in BACKBONES
    module = types.ModuleType(module_name)
    module.__file__ = str(GUIDE)
    sys.modules[module_name] = module
    try:
        exec(compile(renamed(blocks("python")[0]), f"{GUIDE.name} (backbone file)", "exec"), module.__dict__)
        yield module
    finally:
        forget(NAME, module_name)
    assert NAME not in list_backbones() and ALIAS not in BACKBONES


def test_the_guide_has_its_parts():
    python = blocks("python")
    assert len(python) >= 2
    assert "@register_backbone(" in python[0] and "def reset_parameters" in python[0]
    config = yaml.safe_load(blocks("yaml")[0])
    assert config == {"model": {"backbone": "my_encoder", "backbone_options": {"hidden_features": 16}}}
    entry_points = tomllib.loads(blocks("toml")[0])["project"]["entry-points"]["lemurs.backbones"]
    assert entry_points == {"my_encoder": "my_package.my_encoder:MyEncoder"}
    text = GUIDE.read_text()
    for mention in ("lemurs list", "lemurs fit --help", "--model.backbone", "configs/backbones/", "BACKBONES"):
        assert mention in text


def test_the_python_blocks_run(example, capsys):
    namespace: dict = {}
    for number, code in enumerate(blocks("python")[1:], start=2):
        exec(compile(renamed(code), f"{GUIDE.name} (python block {number})", "exec"), namespace)
    assert backbone_class(ALIAS) is example.MyEncoder
    capsys.readouterr()
    assert list_main([]) == 0
    assert f"{NAME} (alias {ALIAS})" in capsys.readouterr().out


def test_the_registry_tests_pass_on_the_example(example):
    for role, in_features, out_features in registry_tests.ROLES:
        registry_tests.test_forward_shapes(NAME, role, in_features, out_features, "flocking")
    registry_tests.test_rollout_gradients_are_finite_for_every_parameter(NAME)
    registry_tests.test_one_adam_step_lowers_the_rollout_loss(NAME)
    registry_tests.test_reset_parameters_redraws_every_weight(NAME)
    registry_tests.test_policy_is_deterministic_and_survives_deepcopy(NAME)
    registry_tests.test_any_size_backbones_run_a_team_of_another_size(NAME)


def test_the_example_keeps_the_head_guarantees(example):
    torch.manual_seed(0)
    policy = create_policy(NAME, "time_varying_swapping", robots=6)
    with torch.no_grad():
        for parameter in policy.parameters():  # far from the initialisation
            parameter.uniform_(-1.0, 1.0)
    state, goal = policy.task.sample_initial(2, torch.Generator().manual_seed(1))
    interconnection, dissipation = policy.dense_operators(state, goal)
    assert torch.allclose(interconnection, -interconnection.transpose(1, 2), atol=1e-6)
    assert torch.linalg.eigvalsh(dissipation.double()).min() >= -1e-6 * dissipation.abs().max().clamp(min=1)
    assert (policy.energy(state, goal) >= 0).all()


def test_the_yaml_config_goes_through_the_cli(example, tmp_path, capsys):
    from lemurs.training import cli_main

    config = tmp_path / "my_encoder.yaml"
    config.write_text(renamed(blocks("yaml")[0]))
    base = GUIDE.parents[1] / "configs" / "base.yaml"
    with pytest.raises(SystemExit) as caught:
        cli_main(["fit", "--config", str(base), "--config", str(config), "--print_config"])
    assert caught.value.code == 0
    resolved = yaml.safe_load(capsys.readouterr().out)
    assert resolved["model"]["backbone"] == NAME
    assert resolved["model"]["backbone_options"] == {"hidden_features": 16}


def install_plugin(root: Path, name: str, code: str, entry_points: dict[str, str]) -> None:
    """A package with the guide's module and a ``*.dist-info`` declaring its entry points."""
    package = root / PACKAGE
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / f"{name}.py").write_text(code)
    info = root / f"{PACKAGE}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {PACKAGE}\nVersion: 0.1\n")
    lines = ["[lemurs.backbones]", *(f"{key} = {value}" for key, value in entry_points.items())]
    (info / "entry_points.txt").write_text("\n".join(lines) + "\n")


@pytest.fixture
def fresh_entry_points(monkeypatch):
    """Make the registry scan its entry-point group again, as in a new process."""
    monkeypatch.setattr(BACKBONES, "_entry_points_loaded", False)
    yield monkeypatch
    for module in [m for m in sys.modules if m == PACKAGE or m.startswith(PACKAGE + ".")]:
        del sys.modules[module]
    importlib.invalidate_caches()


def plugin_entry_points(name: str) -> dict[str, str]:
    table = tomllib.loads(blocks("toml")[0])["project"]["entry-points"]["lemurs.backbones"]
    return {renamed(key, name): renamed(value, name) for key, value in table.items()}


def test_an_installed_package_registers_through_the_entry_point_group(tmp_path, fresh_entry_points):
    name = "guide_plugin_encoder"
    install_plugin(tmp_path, name, renamed(blocks("python")[0], name), plugin_entry_points(name))
    fresh_entry_points.syspath_prepend(str(tmp_path))
    try:
        assert name in list_backbones()
        assert BACKBONES.resolve(ALIAS) == name
        assert backbone_class(name).__module__ == f"{PACKAGE}.{name}"
        policy = create_policy(name, "flocking", robots=5)
        state, goal = policy.task.sample_initial(2, torch.Generator().manual_seed(0))
        assert torch.isfinite(policy.control(state, goal)).all()
    finally:
        forget(name)
    assert name not in list_backbones()


def test_an_entry_point_without_the_decorator_is_registered_under_its_name(tmp_path, fresh_entry_points):
    name = "guide_plugin_undecorated"
    code = re.sub(r"^@register_backbone\(.*\)\n", "", renamed(blocks("python")[0], name), flags=re.MULTILINE)
    assert "@register_backbone" not in code
    install_plugin(tmp_path, name, code, plugin_entry_points(name))
    fresh_entry_points.syspath_prepend(str(tmp_path))
    try:
        assert name in list_backbones()
        assert create_backbone(name, in_features=4, out_features=16).out_features == 16
    finally:
        forget(name)


def test_a_broken_plugin_is_named_in_the_error(tmp_path, fresh_entry_points):
    install_plugin(tmp_path, "unused", "", {"guide_broken": f"{PACKAGE}.missing_module:Nothing"})
    fresh_entry_points.syspath_prepend(str(tmp_path))
    with pytest.raises(ImportError, match="guide_broken"):
        list_backbones()
