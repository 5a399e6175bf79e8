"""``docs/adding-a-task.md`` runs as written.

The guide's Python blocks are executed in order, with the example's names (``my_task``,
``circle``, ``my_package``) replaced by test-only ones that are unregistered afterwards; the
example's expert is checked against values worked out by hand; the registry-wide task,
head and deployment tests are run on it; its YAML config goes through the CLI; and a policy
trains a few steps on it.
"""

from __future__ import annotations

import re
import sys
import tomllib
import types
from pathlib import Path

import pytest
import torch
import yaml

import test_backbones as backbone_tests
import test_deploy as deploy_tests
import test_head as head_tests
import test_tasks as task_tests
from guides import blocks as guide_blocks
from lemurs.cli import list_main
from lemurs.tasks import TASKS, create_task, list_tasks
from lemurs.tasks.base import Task

REPOSITORY = Path(__file__).resolve().parents[1]
GUIDE = REPOSITORY / "docs" / "adding-a-task.md"
NAME, ALIAS, PACKAGE = "guide_example_task", "guide_example_circle", "guide_example_package"


def blocks(language: str) -> list[str]:
    """The guide's fenced code blocks of one language, in order."""
    return guide_blocks(GUIDE.name, language)


def renamed(code: str) -> str:
    """The guide's code with the example's names replaced by test-only ones."""
    code = code.replace("my_package", PACKAGE).replace('"circle"', f'"{ALIAS}"')
    return code.replace("my_task", NAME)


@pytest.fixture
def example():
    """The guide's task file, imported as ``lemurs.tasks.<test name>``."""
    module_name = f"lemurs.tasks.{NAME}"
    assert NAME not in TASKS
    module = types.ModuleType(module_name)
    module.__file__ = str(GUIDE)
    sys.modules[module_name] = module
    try:
        exec(compile(renamed(blocks("python")[0]), f"{GUIDE.name} (task file)", "exec"), module.__dict__)
        yield module
    finally:
        if NAME in TASKS:
            TASKS.unregister(NAME)
        sys.modules.pop(module_name, None)
    assert NAME not in list_tasks() and ALIAS not in TASKS


def test_the_guide_has_its_parts():
    python = blocks("python")
    assert len(python) >= 3
    assert "@register_task(" in python[0] and "def expert_control" in python[0]
    config = yaml.safe_load(blocks("yaml")[0])
    assert config == {"data": {"task": "my_task"}}
    entry_points = tomllib.loads(blocks("toml")[0])["project"]["entry-points"]["lemurs.tasks"]
    assert entry_points == {"my_task": "my_package.my_task:CircleFormation"}
    text = GUIDE.read_text()
    for mention in ("lemurs list", "lemurs generate", "--data.task", "configs/tasks/", "tasks/__init__.py", "TASKS"):
        assert mention in text
    init_line = next(line for line in blocks("text") if line.startswith("from . import"))
    shipped = (REPOSITORY / "tasks" / "__init__.py").read_text()
    assert init_line.replace(" my_task,", "") in shipped  # the guide shows the real import line


def test_the_task_file_imports_only_the_task_base_graphs_and_registry():
    imports = re.findall(r"^from (lemurs\S*) import", blocks("python")[0], flags=re.MULTILINE)
    assert set(imports) == {"lemurs.tasks.base", "lemurs.tasks.graphs", "lemurs.tasks.registry"}


def test_the_python_blocks_run(example, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # the dataset block writes under outputs/
    namespace: dict = {}
    for number, code in enumerate(blocks("python")[1:], start=2):
        exec(compile(renamed(code), f"{GUIDE.name} (python block {number})", "exec"), namespace)
    assert isinstance(namespace["task"], example.CircleFormation)
    assert namespace["dataset"].train.shape == (8, 50, 4, 4)
    assert (tmp_path / "outputs" / f"{NAME}-data").is_dir()
    capsys.readouterr()
    assert list_main([]) == 0
    assert NAME in capsys.readouterr().out


def test_the_expert_matches_hand_values(example):
    """Three robots: 0 and 1 are 0.5 m apart (inside the 1 m range), 2 is far from both.

    strength = (1 − 0.5/1) / sqrt(0.01 + 0.25) = 0.980581, p_0 − p_1 = (−0.3, −0.4):
    u_0 = −0.8 (p_0 − ḡ_0) − v_0 + 0.980581 (−0.3, −0.4) = (0.8 − 0.5 − 0.294174, −0.392232),
    u_1 = −0.8 ((0.3, 0.4) − (−1, 0)) − 0.980581 (−0.3, −0.4) = (−0.745826, 0.072232), u_2 = 0.
    """
    task = create_task(NAME, robots=3)
    state = torch.tensor([[[0.0, 0.0, 0.5, 0.0], [0.3, 0.4, 0.0, 0.0], [5.0, 5.0, 0.0, 0.0]]])
    goal = torch.tensor([[[1.0, 0.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [5.0, 5.0, 0.0, 0.0]]])
    expected = torch.tensor([[[0.005826, -0.392232], [-0.745826, 0.072232], [0.0, 0.0]]])
    assert torch.allclose(task.expert_control(state, goal), expected, atol=1e-5)
    # 1.2 m apart: beyond the range, no push
    state[0, 1, :2] = torch.tensor([0.72, 0.96])
    assert torch.allclose(task.expert_control(state, goal)[0, 1], torch.tensor([-0.8 * 1.72, -0.8 * 0.96]), atol=1e-6)


def test_the_goals_lie_on_the_circle(example):
    task = create_task(ALIAS, robots=8)
    _, goal = task.sample_initial(2, torch.Generator().manual_seed(0))
    radius = max(1.5, 1.5 * 8 / (2 * torch.pi))
    assert torch.allclose(goal[..., :2].norm(dim=-1), torch.full((2, 8), radius), atol=1e-5)
    assert torch.allclose(goal[0, 2, :2], torch.tensor([0.0, radius]), atol=1e-5)  # robot 2 at 90°
    assert (goal[..., 2:] == 0).all()


def test_the_registry_tests_pass_on_the_example(example):
    assert isinstance(create_task(NAME), Task)
    task_tests.test_config_round_trip_and_with_robots(NAME)
    task_tests.test_sampling_is_deterministic(NAME)
    task_tests.test_every_task_declares_a_no_interaction_reference(NAME)
    task_tests.test_pruned_min_distance_equals_all_pairs_at_all_samples(NAME)
    for options, message in [({"robots": 1}, "at least 2"), ({"step": 0.0}, "step must be a positive")]:
        task_tests.test_bad_options_raise_clear_errors(NAME, options, message)
    for role, in_features, out_features in backbone_tests.ROLES:
        backbone_tests.test_forward_shapes("self_attention", role, in_features, out_features, NAME)
    head_tests.test_structure_skew_psd_energy_passivity("self_attention", NAME, "gyrator")
    head_tests.test_locality_time_varying("self_attention", NAME)
    for structure in ("matched", "paper"):
        deploy_tests.test_distributed_equals_centralised(NAME, 4, "gyrator", structure)


def test_the_yaml_config_goes_through_the_cli(example, tmp_path, capsys):
    from lemurs.training import cli_main

    config = tmp_path / "my_task.yaml"
    config.write_text(renamed(blocks("yaml")[0]))
    base = REPOSITORY / "configs" / "base.yaml"
    with pytest.raises(SystemExit) as caught:
        cli_main(["fit", "--config", str(base), "--config", str(config), "--print_config"])
    assert caught.value.code == 0
    resolved = yaml.safe_load(capsys.readouterr().out)
    assert resolved["data"]["task"] == NAME


def test_a_policy_trains_a_few_steps_on_the_example(example, tmp_path):
    from test_training import tiny

    from lemurs.training import fit

    summary = fit(tiny(tmp_path, "--data.task", ALIAS, "--model.closed_loop_trials", "2", steps=4))
    assert summary["status"] == "completed" and summary["task"] == NAME and summary["steps"] == 4
    assert summary["untrained_val_loss"] is not None and summary["final_val_loss"] is not None
