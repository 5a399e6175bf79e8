"""The shipped pretrained examples load from the checkpoint alone and run any team size."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from lemurs.checkpoints import checkpoint_metadata, load_policy

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "pretrained"
PRETRAINED = sorted(EXAMPLES.glob("*.ckpt"))
IMITATION = PRETRAINED


def test_one_example_per_task():
    assert {path.name for path in IMITATION} == {
        "fixed_swapping-self_attention.ckpt",
        "time_varying_swapping-self_attention.ckpt",
        "flocking-self_attention.ckpt",
    }


@pytest.mark.parametrize("path", IMITATION, ids=lambda path: path.stem)
def test_pretrained_example_runs(path):
    policy = load_policy(path)
    own_gains = 2 if policy.own_gains else 0  # the recipe's own spring and damping scalars
    pair_port = 0 if policy.pair_port is None else 4 * 32 + 32 + 32 * 32 + 32 + 32 * 2 + 2  # its MLP, 4 → 32 → 32 → 2
    assert policy.backbone_name == "self_attention" and policy.num_parameters() == 2208 + own_gains + pair_port
    assert path.stem.startswith(policy.task.name)
    assert checkpoint_metadata(path)["best_val_loss"] > 0
    for robots in (4, 12):
        task = policy.task_for(robots)
        state, goal = task.sample_evaluation_initial(2, torch.Generator().manual_seed(0))
        with torch.no_grad():
            trajectory = policy.rollout(state, goal, steps=10)
        assert torch.isfinite(trajectory).all()
        # a trained policy tracks its expert over the first 0.4 s better than standing still would
        expert = task.simulate_expert(state, goal, steps=10)
        learned_error = (trajectory - expert).pow(2).sum((-1, -2)).mean()
        still_error = (state.unsqueeze(0) - expert).pow(2).sum((-1, -2)).mean()
        assert learned_error < still_error
