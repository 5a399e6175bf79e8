"""``lemurs finetune``: the closed-loop objective against hand values, and the command's care
for what is already saved."""

from __future__ import annotations

import math

import pytest
import torch

from lemurs.checkpoints import load_policy, save_policy
from lemurs.head import create_policy
from lemurs.training.closed_loop import closed_loop_objective
from lemurs.training.finetune import FinetuneError, finetune, main


def test_objective_matches_hand_values() -> None:
    # two robots, three samples; goals at (0, 0) and (1, 0)
    goal = torch.tensor([[[0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]]])
    positions = [
        [[0.0, 0.0], [0.02, 0.0]],  # 0.02 m apart: hinge 0.05 - 0.02 = 0.03
        [[0.1, 0.0], [1.0, 0.0]],  # apart
        [[0.0, 0.3], [1.0, -0.4]],  # apart; distances to the goals 0.3 and 0.4
    ]
    trajectory = torch.zeros(3, 1, 2, 4)
    trajectory[..., :2] = torch.tensor(positions)[:, None]
    objective, reach, collide = closed_loop_objective(trajectory, goal, tail=2, safe_distance=0.05, collision_weight=10.0)
    # reach: mean over the last 2 samples and 2 robots of the squared distances 0.01, 0, 0.09, 0.16
    assert reach.item() == pytest.approx((0.01 + 0.0 + 0.09 + 0.16) / 4)
    # collide: both ordered pairs of sample 0, averaged over the 3 samples (one trial)
    assert collide.item() == pytest.approx(2 * 0.03**2 / 3, rel=1e-5)  # float32, smoothing 1e-9 m²
    assert objective.item() == pytest.approx(reach.item() + 10.0 * collide.item(), rel=1e-6)


def test_objective_gradient_is_finite_when_robots_coincide() -> None:
    trajectory = torch.zeros(2, 1, 3, 4, requires_grad=True)
    goal = torch.ones(1, 3, 4)
    objective, _, collide = closed_loop_objective(trajectory, goal, tail=1)
    (gradient,) = torch.autograd.grad(objective, trajectory)
    # 6 ordered pairs at 0 m in each of the 2 samples: the per-sample sum, averaged
    assert collide.item() == pytest.approx(6 * (0.05 - math.sqrt(1e-9)) ** 2, rel=1e-5)
    assert torch.isfinite(gradient).all()


def _short_policy(tmp_path):
    torch.manual_seed(0)  # the same start whatever ran before
    policy = create_policy("self_attention", "fixed_swapping", robots=4, task_options={"samples": 25})
    return save_policy(policy, tmp_path / "start.ckpt", run="short-s3", seed=3)


def test_finetune_lowers_the_objective_and_keeps_the_input(tmp_path) -> None:
    start = _short_policy(tmp_path)
    before = start.read_bytes()
    out = tmp_path / "tuned.ckpt"
    arguments = ["--steps", "6", "--lr", "0.02", "--robots", "4", "--trials", "4", "--tail", "0.2", "--no-compile"]
    assert main([str(start), "--out", str(out), *arguments]) == 0
    assert start.read_bytes() == before  # only read
    tuned, original = load_policy(out), load_policy(start)
    changed = [not torch.equal(a, b) for a, b in zip(tuned.state_dict().values(), original.state_dict().values())]
    assert any(changed)
    metadata = torch.load(out, weights_only=False)["hyper_parameters"]
    history = metadata["finetune_history"]
    # where the tuned policy came from travels with it
    assert metadata["finetuned_from"] == str(start) and metadata["trained"] == {"run": "short-s3", "seed": 3}
    assert len(history) == 6 and all(math.isfinite(record["objective"]) for record in history)
    assert metadata["rollouts"] == "eager"
    # the same starts, scored before and after: the tuned policy ends nearer its goals
    task = original.task
    state, goal = task.sample_initial(8, torch.Generator().manual_seed(5))
    with torch.no_grad():
        scores = [
            closed_loop_objective(p.rollout(state, goal, task.samples, dynamics="robots"), goal, 5)[0].item()
            for p in (original, tuned)
        ]
    assert scores[1] < scores[0]


def test_finetune_refuses_to_replace_a_file_or_its_input(tmp_path, capsys) -> None:
    start = _short_policy(tmp_path)
    taken = tmp_path / "taken.ckpt"
    taken.write_bytes(b"kept")
    assert main([str(start), "--out", str(taken), "--steps", "1"]) == 2
    assert "exists; pass --overwrite" in capsys.readouterr().err
    assert taken.read_bytes() == b"kept"
    assert main([str(start), "--out", str(start), "--steps", "1", "--overwrite"]) == 2
    assert "is the checkpoint being tuned" in capsys.readouterr().err


def test_finetune_names_bad_input(tmp_path, capsys) -> None:
    policy = create_policy("mlp", "fixed_swapping", robots=4, task_options={"samples": 25})
    with pytest.raises(FinetuneError, match="fixed-size encoder built for teams of 4 robots; pass 4"):
        finetune(policy, steps=1, robots=[12])
    with pytest.raises(FinetuneError, match="steps must be a positive integer"):
        finetune(policy, steps=0, robots=[4])
    corrupt = tmp_path / "corrupt.ckpt"
    corrupt.write_bytes(b"not a checkpoint")
    assert main([str(corrupt), "--out", str(tmp_path / "x.ckpt")]) == 2
    assert "error" in capsys.readouterr().err
    assert not (tmp_path / "x.ckpt").exists()


def test_finetune_stops_on_a_non_finite_objective_and_writes_nothing(tmp_path, capsys) -> None:
    policy = create_policy("self_attention", "fixed_swapping", robots=4, task_options={"samples": 25})
    with torch.no_grad():
        next(policy.parameters()).fill_(float("nan"))
    with pytest.raises(FinetuneError, match="nothing was written"):
        finetune(policy, steps=1, robots=[4], trials=2)
    start = save_policy(policy, tmp_path / "nan.ckpt")
    out = tmp_path / "tuned.ckpt"
    assert main([str(start), "--out", str(out), "--steps", "1", "--trials", "2", "--robots", "4", "--no-compile"]) == 2
    assert "nothing was written" in capsys.readouterr().err
    assert not out.exists()


def _tune(start, out, *extra: str) -> tuple[str, list[float]]:
    arguments = ["--steps", "3", "--lr", "0.02", "--robots", "4", "--trials", "2", "--tail", "0.2", *extra]
    assert main([str(start), "--out", str(out), *arguments]) == 0
    metadata = torch.load(out, weights_only=False)["hyper_parameters"]
    return metadata["rollouts"], [record["objective"] for record in metadata["finetune_history"]]


def test_compiled_tuning_follows_the_eager_one(tmp_path, monkeypatch, capsys) -> None:
    """The default ``--compile`` path (its plumbing: ``∇H`` by ``torch.func.grad``, the check
    against eager on the first rollout, the compile itself left out) tunes as eager does; the
    checkpoint says which path ran and does not store the choice in the policy."""
    from lemurs import compiled

    monkeypatch.setattr(compiled, "compile_function", lambda function, dynamic=None: function)
    start = _short_policy(tmp_path)
    eager_path, eager = _tune(start, tmp_path / "eager.ckpt", "--no-compile")
    compiled_path, fast = _tune(start, tmp_path / "compiled.ckpt")
    assert (eager_path, compiled_path) == ("eager", "compiled")
    assert fast == pytest.approx(eager, rel=1e-5) and len(set(eager)) == 3  # three different steps
    assert '"rollouts": "compiled"' in capsys.readouterr().out
    assert not load_policy(tmp_path / "compiled.ckpt").compile_enabled
    # a time-varying graph rolls out eager unless --compile is given
    varying = save_policy(
        create_policy("self_attention", "time_varying_swapping", robots=4, task_options={"samples": 25}), tmp_path / "tv.ckpt"
    )
    assert _tune(varying, tmp_path / "tv-default.ckpt", "--steps", "1")[0] == "eager"
    assert _tune(varying, tmp_path / "tv-compiled.ckpt", "--steps", "1", "--compile")[0] == "compiled"


@pytest.mark.slow
def test_compiled_tuning_follows_the_eager_one_with_a_real_compile(tmp_path) -> None:
    start = _short_policy(tmp_path)
    _, eager = _tune(start, tmp_path / "eager.ckpt", "--no-compile")
    path, fast = _tune(start, tmp_path / "compiled.ckpt")
    assert path == "compiled" and fast == pytest.approx(eager, rel=1e-4)


class _SquaredEnergy:
    """A stand-in policy whose H is the sum of the squared state entries (hand-checkable)."""

    def energy(self, state: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        return state.pow(2).sum((1, 2))


def test_energy_rises_against_hand_values() -> None:
    from lemurs.training.closed_loop import energy_rises

    # one trial, one robot: H = 4, 9, 9, 1 along the samples (x = 2, 3, 3, 1 in one entry)
    trajectory = torch.zeros(4, 1, 1, 4)
    trajectory[:, 0, 0, 0] = torch.tensor([2.0, 3.0, 3.0, 1.0])
    goal = torch.zeros(1, 1, 4)
    # the one rise, (9 - 4) / 4 = 1.25, beyond the tolerance 0.25: 1.0; the fall and the flat step add nothing
    assert energy_rises(_SquaredEnergy(), trajectory, goal, tolerance=0.25).item() == pytest.approx(1.0)
    # a second trial that never rises leaves the sum, and halves the mean over trials
    two = torch.cat([trajectory, torch.ones(4, 1, 1, 4)], dim=1)
    assert energy_rises(_SquaredEnergy(), two, torch.zeros(2, 1, 4), tolerance=0.25).item() == pytest.approx(0.5)


def test_finetune_with_the_energy_term_records_it(tmp_path) -> None:
    policy = create_policy("self_attention", "fixed_swapping", robots=4, task_options={"samples": 25})
    history = finetune(policy, steps=1, robots=[4], trials=2, tail=0.2, energy_weight=10.0)
    assert "energy_rises_n4" in history[0] and history[0]["energy_rises_n4"] >= 0
    with pytest.raises(FinetuneError, match="energy_weight must be non-negative"):
        finetune(policy, steps=1, robots=[4], energy_weight=-1.0)
