"""``docs/adding-a-loss.md`` runs as written: the loss it registers is chosen by ``model.loss``
(the guide's YAML), has the hand-worked value of a coasting policy, and trains a few steps of
``lemurs fit`` to a curve other than the default loss's."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml

import test_losses
import test_training
from guides import blocks
from lemurs.losses import LOSSES, list_losses
from lemurs.training import fit

GUIDE = "adding-a-loss.md"
NAME = "position_only"


@pytest.fixture
def registered():
    assert NAME not in LOSSES
    namespace: dict = {}
    (code,) = blocks(GUIDE, "python")
    exec(compile(code, f"{GUIDE} (python block)", "exec"), namespace)
    try:
        yield namespace["position_only_loss"]
    finally:
        LOSSES.unregister(NAME)
    assert NAME not in list_losses()


def test_the_yaml_block_chooses_the_loss() -> None:
    (config,) = blocks(GUIDE, "yaml")
    assert yaml.safe_load(config) == {"model": {"loss": NAME}}
    text = (Path(__file__).resolve().parents[1] / "docs" / GUIDE).read_text()
    assert "--model.loss position_only" in text and "LOSSES" in text and "lemurs.losses" in text


def test_the_registered_loss_has_the_hand_worked_value(registered) -> None:
    assert LOSSES.get("Position-Only") is registered  # names as every registry reads them
    policy = test_losses.coasting_policy()
    demonstration, goal = test_losses.windows()
    loss, rollout = registered(policy, demonstration, goal)
    step = policy.task.step
    # positions only: window 0, robot 0 at x = 1 + kT against x = 1; window 1, robot 1 at y = -2 + 0.5 kT
    first = sum((k * step) ** 2 for k in (1, 2)) / 2
    second = sum((0.5 * k * step) ** 2 for k in (1, 2)) / 2
    assert loss.item() == pytest.approx((first + second) / 2, rel=1e-12)
    assert rollout.shape == demonstration.shape


def test_the_loss_trains_and_differs_from_the_default(registered, tmp_path) -> None:
    runs = {}
    for loss in ("window", NAME):
        summary = fit(test_training.tiny(tmp_path, "--model.loss", loss, steps=4, name=loss))
        assert summary["status"] == "completed"
        run_dir = Path(summary["run_dir"])
        config = yaml.safe_load((run_dir / "config.yaml").read_text())
        assert config["model"]["loss"] == loss
        runs[loss] = test_training.column(test_training.read_metrics(run_dir), "train_loss")
    assert len(runs[NAME]) == len(runs["window"]) == 4
    assert all(torch.isfinite(torch.tensor(runs[NAME])))
    # same weights and windows at the first step: the position error alone is below the full state error
    assert runs[NAME][0] < runs["window"][0]
    assert runs[NAME] != runs["window"]
