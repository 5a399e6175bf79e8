"""The shipped pretrained examples load from the checkpoint alone and run any team size."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from lemurs.checkpoints import checkpoint_metadata, load_policy

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "pretrained"
PRETRAINED = sorted(EXAMPLES.glob("*.ckpt"))
#: ``lemurs finetune`` outputs of an example (``{task}-{backbone}-tuned.ckpt``).
TUNED = [path for path in PRETRAINED if path.stem.endswith("-tuned")]
IMITATION = [path for path in PRETRAINED if path not in TUNED]


def test_one_example_per_task():
    assert {path.name for path in IMITATION} == {
        "fixed_swapping-self_attention.ckpt",
        "time_varying_swapping-self_attention.ckpt",
        "flocking-self_attention.ckpt",
    }
    assert {path.name for path in TUNED} == {"fixed_swapping-self_attention-tuned.ckpt"}


@pytest.mark.parametrize("path", IMITATION, ids=lambda path: path.stem)
def test_pretrained_example_runs(path):
    policy = load_policy(path)
    own_gains = 2 if policy.own_gains else 0  # the recipe's own spring and damping scalars
    assert policy.backbone_name == "self_attention" and policy.num_parameters() == 2208 + own_gains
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


def _final_distance(policy, robots: int) -> float:
    task = policy.task_for(robots)
    state, goal = task.sample_evaluation_initial(2, torch.Generator().manual_seed(0))
    with torch.no_grad():
        trajectory = policy.rollout(state, goal, steps=task.samples)
    assert torch.isfinite(trajectory).all()
    return float((trajectory[-1, ..., :2] - goal[..., :2]).norm(dim=-1).mean())


@pytest.mark.parametrize("path", TUNED, ids=lambda path: path.stem)
def test_tuned_example_ends_nearer_the_goals_than_the_example_it_was_tuned_from(path):
    """A tuned example is its imitation example after ``lemurs finetune``: the same policy
    shape, its tuning and origin in the metadata, and its 10 s closed loop ends nearer the goals."""
    tuned = load_policy(path)
    source = load_policy(EXAMPLES / path.name.replace("-tuned", ""))
    assert tuned.config == source.config
    metadata = checkpoint_metadata(path)
    assert metadata["finetune"]["steps"] > 0 and len(metadata["finetune_history"]) == metadata["finetune"]["steps"]
    assert metadata["trained"]["best_val_loss"] > 0
    for robots in (4, 12):
        assert _final_distance(tuned, robots) < _final_distance(source, robots)
