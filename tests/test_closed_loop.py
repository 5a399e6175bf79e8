"""Training and evaluation aimed at the closed loop: what the robots execute (ṗ = v, v̇ = u).

References are written here: plain Euler loops of the robots' dynamics with ``policy.control``,
one hand-written Euler step of the expert, and hand-worked loss weights.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

import lemurs
from lemurs.checkpoints import load_policy, read_checkpoint, save_policy
from lemurs.training.closed_loop import ExpertRelabelling, closed_loop_distance
from lemurs.training import DemonstrationDataModule
from lemurs.studies.evaluate import evaluate
from lemurs.training import ConfigError, LemursModule, fit, window_loss

BASE = Path(__file__).resolve().parents[1] / "configs" / "base.yaml"
QUICKSTART = Path(__file__).resolve().parents[1] / "configs" / "quickstart.yaml"


def randomise(policy, seed: int, scale: float = 0.3):
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for parameter in policy.parameters():
            parameter.copy_(scale * (2 * torch.rand(parameter.shape, generator=generator) - 1))
    return policy


def euler_loop(step: float, steps: int, state, field):
    """``x_{k+1} = x_k + T · field(x_k)``, written out."""
    for _ in range(steps):
        state = state + step * field(state)
    return state


def final_distance(state, goal) -> float:
    return float(((state[..., :2] - goal[..., :2]) ** 2).sum(-1).sqrt().mean())


def test_evaluation_of_a_desired_mode_checkpoint_reports_what_the_robots_execute(tmp_path):
    policy = randomise(lemurs.create_policy("self_attention", "fixed_swapping", structure="paper", dynamics="desired"), 1)
    checkpoint = save_policy(policy, tmp_path / "desired.ckpt")
    steps = 30
    report = evaluate(checkpoint, robots=[4], trials=3, horizon=steps * policy.task.step, write=False, progress=False)
    state, goal = policy.task.sample_evaluation_initial(3, torch.Generator().manual_seed(0))
    with torch.no_grad():
        executed = euler_loop(
            policy.task.step, steps, state, lambda x: torch.cat([x[..., 2:], policy.control(x, goal)], dim=-1)
        )
        desired = euler_loop(policy.task.step, steps, state, lambda x: policy.evaluate(x, goal).flow)
    record = report["team_sizes"][0]
    assert report["settings"]["dynamics"] == "robots" and report["settings"]["trained_dynamics"] == "desired"
    assert record["metrics"]["final_distance_learned"]["mean"] == pytest.approx(final_distance(executed, goal), rel=1e-5)
    assert record["desired_flow"]["final_distance"]["mean"] == pytest.approx(final_distance(desired, goal), rel=1e-5)
    assert abs(final_distance(executed, goal) - final_distance(desired, goal)) > 1e-3  # the two differ here


def test_closed_loop_distance_is_the_executed_rollouts_final_distance():
    policy = randomise(lemurs.create_policy("self_attention", "time_varying_swapping"), 2)
    distance = closed_loop_distance(policy, robots=6, trials=2, seed=5, steps=20)
    task = policy.task_for(6)
    state, goal = task.sample_evaluation_initial(2, torch.Generator().manual_seed(5))
    with torch.no_grad():
        final = euler_loop(task.step, 20, state, lambda x: torch.cat([x[..., 2:], policy.control(x, goal)], dim=-1))
    expected = ((final[..., :2] - goal[..., :2]) ** 2).sum(-1).sqrt().mean(-1)
    assert torch.allclose(distance, expected, rtol=1e-5)


def test_relabelled_windows_start_at_visited_states_and_follow_the_expert():
    policy = randomise(lemurs.create_policy("self_attention", "fixed_swapping"), 3)
    relabelling = ExpertRelabelling([4], trials=3, windows=7, window=4, capacity=10, seed=0)
    relabelling.refresh(policy)
    batch = relabelling.batch(4, 5)
    assert batch["trajectory"].shape == (4, 5, 4, 4) and batch["goal"].shape == (5, 4, 4)
    task = policy.task
    first = batch["trajectory"][0]
    control = task.expert_control(first, batch["goal"])
    by_hand = first + task.step * torch.cat([first[..., 2:], control], dim=-1)
    assert torch.allclose(batch["trajectory"][1], by_hand, atol=1e-6)
    # the starts are states of the policy's own rollouts from fresh starts, not demonstrations:
    # a second refresh adds more and the buffer keeps the newest `capacity`
    relabelling.refresh(policy)
    assert relabelling.buffers[4]["goal"].shape[0] == 10


def test_training_loss_weighs_other_team_sizes_per_robot():
    module = LemursModule(robots=4)
    generator = torch.Generator().manual_seed(0)
    main = {"trajectory": torch.randn(3, 2, 4, 4, generator=generator), "goal": torch.randn(2, 4, 4, generator=generator)}
    other = {"trajectory": torch.randn(3, 1, 8, 4, generator=generator), "goal": torch.randn(1, 8, 4, generator=generator)}
    loss, _ = module.compute_loss({**main, "extra": [other]}, training=True)
    main_loss, _ = window_loss(module.policy, main["trajectory"], main["goal"])
    other_loss, _ = window_loss(module.policy, other["trajectory"], other["goal"])
    assert loss.item() == pytest.approx((main_loss.item() + other_loss.item() * 4 / 8) / 2, rel=1e-6)
    plain, _ = module.compute_loss({**main, "extra": [other]})  # validation: the training size only
    assert plain.item() == pytest.approx(main_loss.item(), rel=1e-6)


def test_window_curriculum_cuts_windows_in_stages():
    module = LemursModule(window_curriculum=[2, 3, 5])
    seen = []
    for step in (0, 3, 4, 7, 9):
        module._trainer = SimpleNamespace(max_steps=10, global_step=step)
        seen.append(module.current_window())
    assert seen == [2, 2, 3, 5, 5]
    with pytest.raises(ValueError, match="window_curriculum lengths must be ≥ 2"):
        LemursModule(window_curriculum=[1, 5])


def test_mixed_team_sizes_in_the_training_batches(tmp_path):
    module = DemonstrationDataModule(
        robots=4, trajectories=3, samples=12, batch_size=8, eval_windows=4, mixed_robots=[8, 4], cache_dir=str(tmp_path)
    )
    module.setup()
    batch = next(iter(module.train_windows(seed=0)))
    assert batch["goal"].shape == (8, 4, 4)
    assert [extra["goal"].shape for extra in batch["extra"]] == [(4, 8, 4)]  # 8 · 4 / 8 windows of 8 robots
    dataset = module.mixed_datasets[8]
    assert any(torch.equal(batch["extra"][0]["goal"][0], goal) for goal in dataset.train_goal)
    with pytest.raises(ValueError, match="robots must be even"):
        DemonstrationDataModule(robots=4, mixed_robots=[5], cache_dir=str(tmp_path))


def tiny(tmp_path: Path, *extra: str, steps: int = 4) -> list[str]:
    return [
        "--config", str(BASE),
        "--run_root", str(tmp_path / "runs"),
        "--wandb_mode", "disabled",
        "--data.cache_dir", str(tmp_path / "data"),
        "--data.trajectories", "4",
        "--data.samples", "20",
        "--data.batch_size", "8",
        "--data.eval_windows", "8",
        "--trainer.max_steps", str(steps),
        "--trainer.val_check_interval", "2",
        "--trainer.enable_progress_bar", "false",
        "--trainer.enable_model_summary", "false",
        *extra,
    ]  # fmt: skip


def test_best_checkpoint_is_chosen_by_the_closed_loop(tmp_path):
    summary = fit(tiny(tmp_path, "--model.closed_loop_robots", "[4, 6]", "--model.closed_loop_trials", "2"))
    run_dir = Path(summary["run_dir"])
    import csv

    rows = list(csv.DictReader((run_dir / "metrics.csv").open()))
    distances = [float(row["val_final_distance"]) for row in rows if row.get("val_final_distance")]
    per_size = [
        (float(row["val_final_distance_n4"]) + float(row["val_final_distance_n6"])) / 2
        for row in rows
        if row.get("val_final_distance")
    ]
    losses = [float(row["val_loss"]) for row in rows if row.get("val_loss")]
    assert len(distances) == 2 and distances == pytest.approx(per_size, rel=1e-6)
    assert summary["best_by"] == "val_final_distance" and summary["best_score"] == pytest.approx(min(distances))
    assert summary["best_val_loss"] == pytest.approx(min(losses))
    stored = json.loads((run_dir / "summary.json").read_text())
    assert stored["best_score"] == pytest.approx(min(distances))
    best = read_checkpoint(run_dir / "checkpoints" / "best.ckpt")
    chosen = best["callbacks"]
    assert any("val_final_distance" in str(key) for key in chosen)


def test_closed_loop_choice_needs_the_closed_loop_validation(tmp_path):
    with pytest.raises(ConfigError, match="--best_by closed_loop needs the closed-loop validation"):
        fit(tiny(tmp_path, "--model.closed_loop_robots", "[]"))
    summary = fit(tiny(tmp_path, "--model.closed_loop_robots", "[]", "--best_by", "val_loss", steps=2))
    assert summary["best_by"] == "val_loss" and summary["best_score"] == pytest.approx(summary["best_val_loss"])


def test_mixed_sizes_need_an_any_size_backbone(tmp_path):
    with pytest.raises(ConfigError, match=r"data.mixed_robots \[8\] needs a backbone that works at any team size"):
        fit(tiny(tmp_path, "--model.backbone", "mlp", "--data.mixed_robots", "[8]"))


def test_checkpoints_from_before_the_matched_head_load_the_paper_head(tmp_path):
    policy = randomise(lemurs.create_policy("self_attention", "fixed_swapping", structure="paper"), 4)
    path = save_policy(policy, tmp_path / "old.ckpt")
    payload = torch.load(path, weights_only=False)
    for key in ("structure", "anchor"):
        payload["hyper_parameters"]["policy_config"].pop(key)
    torch.save(payload, path)
    loaded = load_policy(path)
    state, goal = policy.task.sample_initial(2, torch.Generator().manual_seed(0))
    assert loaded.structure == "paper"
    assert torch.equal(loaded.control(state, goal), policy.control(state, goal))


def test_a_short_default_training_run_brings_the_robots_near_their_goals(tmp_path):
    """The default recipe (configs/quickstart.yaml), cut to a CI-sized run with a CI-sized tuning
    stage, ends near the goals at n = 4 on fixed swapping: a regression of closed-loop quality
    fails here. The run directory is evaluated, as the main job does: its tuned policy."""
    summary = fit(
        [
            "--config", str(QUICKSTART),
            "--run_root", str(tmp_path / "runs"),
            "--wandb_mode", "disabled",
            "--data.cache_dir", str(tmp_path / "data"),
            "--data.trajectories", "100",
            "--trainer.max_steps", "150",
            "--trainer.val_check_interval", "50",
            "--trainer.enable_progress_bar", "false",
            "--trainer.enable_model_summary", "false",
            "--tuning.steps", "3",
            "--tuning.robots", "[4]",
            "--tuning.trials", "4",
        ]  # fmt: skip
    )
    run_dir = Path(summary["run_dir"])
    report = evaluate(run_dir, robots=[4], trials=10, write=False, progress=False)
    assert Path(report["checkpoint"]).name == "tuned.ckpt"
    checkpoint = run_dir / "checkpoints" / "best.ckpt"
    metrics = report["team_sizes"][0]["metrics"]
    assert metrics["diverged"]["mean"] == 0
    assert metrics["final_distance_learned"]["mean"] <= 0.5, metrics["final_distance_learned"]
    # the head's own spring and damping alone reach the goals; what training adds is following
    # the expert on the way: the test loss per robot must fall well below the untrained policy's
    from lemurs.benchmarks.closed_loop import untrained_policy

    untrained = evaluate(untrained_policy(checkpoint, 0), robots=[4], trials=10, write=False, progress=False)
    before = untrained["team_sizes"][0]["metrics"]["loss_per_robot"]["mean"]
    assert metrics["loss_per_robot"]["mean"] <= before / 2, (metrics["loss_per_robot"]["mean"], before)


def test_closed_loop_bench_reports_the_policy_before_training_beside_it(tmp_path):
    """``lemurs bench closed-loop --untrained-too``: every run also as its untrained policy
    (same config, weights drawn with the run's seed), with the absolute test loss per robot."""
    import argparse
    import json

    from lemurs.benchmarks import closed_loop

    summary = fit(tiny(tmp_path, "--model.closed_loop_robots", "[4]", "--model.closed_loop_trials", "2", steps=6))
    run_dir = Path(summary["run_dir"])
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    entry = {"name": "r", "task": "fixed_swapping", "backbone": "self_attention", "seed": 0, "overrides": {},
             "status": "completed", "run_dir": str(run_dir)}  # fmt: skip
    (sweep / "index.json").write_text(json.dumps({"name": "tiny", "runs": [entry]}))
    args = argparse.Namespace(sweep=str(sweep), robots=[4, 6], trials=2, seed=0, untrained_too=True)
    rows = closed_loop.run(args)
    assert sorted((row["variant"], row["robots"]) for row in rows) == [
        ("default", 4), ("default", 6), ("default (untrained)", 4), ("default (untrained)", 6)
    ]
    assert all(row["loss_per_robot"] > 0 for row in rows)
    trained = {row["robots"]: row for row in rows if row["variant"] == "default"}
    untrained = {row["robots"]: row for row in rows if row["variant"] != "default"}
    assert trained[4]["final_learned"] != untrained[4]["final_learned"]
    assert trained[4]["final_expert"] == untrained[4]["final_expert"]  # the same starts
    # the untrained policy is the run's config with fresh weights from the run's seed
    from lemurs.checkpoints import load_policy
    from lemurs.head import create_policy

    rebuilt = closed_loop.untrained_policy(run_dir / "checkpoints" / "best.ckpt", 0)
    config = load_policy(run_dir / "checkpoints" / "best.ckpt").config
    torch.manual_seed(0)
    fresh = create_policy(**config)
    for a, b in zip(rebuilt.state_dict().values(), fresh.state_dict().values()):
        assert torch.equal(a, b)


def test_closed_loop_bench_evaluates_checkpoints_given_as_seeds(tmp_path):
    """``lemurs bench closed-loop --checkpoints A B``: one variant, one seed per checkpoint, its
    figures the mean of each checkpoint's own evaluation; an unreadable file is a clear error."""
    import argparse

    from lemurs.benchmarks import closed_loop
    from lemurs.checkpoints import save_policy
    from lemurs.head import create_policy
    from lemurs.studies.evaluate import evaluate

    paths = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        paths.append(tmp_path / f"s{seed}.ckpt")
        save_policy(create_policy("self_attention", "fixed_swapping", robots=4), paths[-1])
    args = argparse.Namespace(sweep=None, checkpoints=[str(p) for p in paths], label="tuned", robots=[4], trials=2, seed=0)
    (row,) = closed_loop.run(args)
    assert (row["variant"], row["task"], row["robots"], row["seeds"]) == ("tuned", "fixed_swapping", 4, 2)
    each = [evaluate(p, robots=[4], trials=2, write=False, progress=False)["team_sizes"][0]["metrics"] for p in paths]
    assert row["final_learned_per_seed"] == pytest.approx([m["final_distance_learned"]["mean"] for m in each])
    assert row["final_learned"] == pytest.approx(sum(m["final_distance_learned"]["mean"] for m in each) / 2)
    (tmp_path / "broken.ckpt").write_bytes(b"not a checkpoint")
    args.checkpoints = [str(tmp_path / "broken.ckpt")]
    with pytest.raises(SystemExit, match="broken.ckpt"):
        closed_loop.run(args)


def test_closed_loop_tracking_loss_is_the_test_loss_against_the_expert():
    """Hand check: the expert's own closed loop scores zero; a policy that stands still scores
    the mean over the 10 s of the expert's squared distance from the start."""
    from lemurs.head import create_policy
    from lemurs.training.closed_loop import closed_loop_scores

    policy = create_policy("self_attention", "fixed_swapping", robots=4)
    task = policy.task_for(4)
    state, goal = task.sample_evaluation_initial(3, torch.Generator().manual_seed(2))
    steps = 80  # 3.2 s: the expert's pair terms have acted in every trial
    expert = task.simulate_expert(state, goal, steps)
    original = policy.rollout
    try:
        policy.rollout = lambda start, goal, steps, **_: start.unsqueeze(0).expand(steps + 1, *start.shape).clone()
        distance, loss, ratio = closed_loop_scores(policy, 4, trials=3, seed=2, steps=steps)
        policy.rollout = lambda start, goal, steps, **_: task.simulate_expert(start, goal, steps)
        _, zero, zero_ratio = closed_loop_scores(policy, 4, trials=3, seed=2, steps=steps)
    finally:
        policy.rollout = original
    expected = (expert[1:] - state.unsqueeze(0)).pow(2).sum(dim=(2, 3)).mean(dim=0) / 4
    torch.testing.assert_close(loss, expected)
    # the interaction ratio: the robots' mean distance to the expert's over the reference's
    reference = task.simulate_expert(state, goal, steps, control=task.reference_control)
    still = (expert[1:, ..., :2] - state[..., :2].unsqueeze(0)).norm(dim=-1).mean(dim=(0, 2))
    ignoring = (expert[1:, ..., :2] - reference[1:, ..., :2]).norm(dim=-1).mean(dim=(0, 2))
    torch.testing.assert_close(ratio, still / ignoring)
    torch.testing.assert_close(zero_ratio, torch.zeros(3))
    torch.testing.assert_close(zero, torch.zeros(3))
    torch.testing.assert_close(distance, (state[..., :2] - goal[..., :2]).norm(dim=-1).mean(dim=-1))


def test_best_checkpoint_by_the_closed_loop_tracking_loss(tmp_path):
    summary = fit(tiny(tmp_path, "--model.closed_loop_robots", "[4]", "--model.closed_loop_trials", "2",
                       "--best_by", "closed_loop_tracking"))  # fmt: skip
    import csv

    rows = list(csv.DictReader((Path(summary["run_dir"]) / "metrics.csv").open()))
    losses = [float(row["val_tracking_loss"]) for row in rows if row.get("val_tracking_loss")]
    assert len(losses) == 2
    assert summary["best_by"] == "val_tracking_loss"
    assert summary["best_score"] == pytest.approx(min(losses))


def test_euler_energy_bench_tells_the_euler_step_from_edge_changes():
    """On a fixed graph every rise of H lies in the first second and shrinks 4× per halving of T
    (the Euler step's T² term), while dH/dt ≤ 0 at every sampled state."""
    from lemurs.benchmarks.euler_energy import measure
    from lemurs.head import create_policy

    torch.manual_seed(0)
    policy = create_policy("self_attention", "fixed_swapping", robots=4, own_gains=True, damping_floor=0.5).eval()
    coarse, fine = (measure(policy, 4, division, trials=2, seed=0) for division in (1, 2))
    for row in (coarse, fine):
        assert row["rising_steps_per_trial"] > 0 and row["rising_within_first_s"] == 1.0
        assert row["rising_at_edge_changes"] == 0.0 and row["dhdt_nonpositive"] == 1.0
    assert fine["step_s"] == pytest.approx(0.02)
    assert 3.0 < coarse["largest_relative_rise"] / fine["largest_relative_rise"] < 5.0


def test_edge_changes_by_hand():
    """Flocking (range 1.2 m): two robots 2.0, 1.1, 1.0 then 1.3 m apart gain an edge, keep it, lose it."""
    from lemurs.benchmarks.euler_energy import edge_changes

    task = lemurs.create_task("flocking", robots=2)
    gaps = [2.0, 1.1, 1.0, 1.3]
    trajectory = torch.tensor([[[[0.0, 0.0, 0.0, 0.0], [gap, 0.0, 0.0, 0.0]]] for gap in gaps])  # [4, 1, 2, 4]
    assert edge_changes(task, trajectory, chunk=2)[:, 0].tolist() == [True, False, True]
    fixed = lemurs.create_task("fixed_swapping", robots=2)
    assert not edge_changes(fixed, trajectory).any()


def test_euler_energy_bench_writes_its_table(tmp_path, capsys):
    from lemurs.bench import main
    from lemurs.benchmarks.euler_energy import DEFAULT_CHECKPOINTS

    out = tmp_path / "euler.json"
    code = main(["euler-energy", "--checkpoints", DEFAULT_CHECKPOINTS[0], "--robots", "4", "--divisions", "1", "--trials", "1", "--json", str(out)])
    assert code == 0 and "rising_at_edge_changes" in capsys.readouterr().out
    (row,) = json.loads(out.read_text())["rows"]
    assert row["task"] == "fixed_swapping" and row["division"] == 1 and 0.9 < row["h_nonincreasing"] < 1.0


def test_expert_terms_bench_separates_the_pair_terms(tmp_path, capsys):
    """``lemurs bench expert-terms``: the paper pair term is a potential's (no net push on the
    team), the release one drives the centroid; dropping it leaves the expert's final distance."""
    from lemurs.bench import main

    out = tmp_path / "terms.json"
    code = main(["expert-terms", "--tasks", "time_varying_swapping", "--robots", "4", "12", "--trials", "2", "--json", str(out)])
    assert code == 0 and "pair_sum" in capsys.readouterr().out
    rows = {(row["variant"], row["robots"]): row for row in json.loads(out.read_text())["rows"]}
    assert set(rows) == {("release", 4), ("release", 12), ("paper", 4), ("paper", 12)}
    for n in (4, 12):
        assert rows["paper", n]["pair_sum"] < 1e-5 * rows["paper", n]["pair_term"]
        assert rows["release", n]["pair_sum"] > 0.5 * rows["release", n]["pair_term"] > 0
        assert rows["release", n]["loss_per_robot"] > 0
    assert rows["release", 4]["growth"] == 1.0
    assert abs(rows["release", 4]["final_without"] - rows["release", 4]["final_expert"]) < 0.05


def test_bench_targets_hand_worked():
    """``meets`` of ``lemurs bench closed-loop``: the ratio target by team size (0.5 to 64 robots,
    0.7 beyond on swapping; 0.15 on flocking), close pairs against the expert's, the matched head's
    dH/dt ≤ 0 on 99 % of the sampled executed states, no divergence."""
    from lemurs.benchmarks.closed_loop import _misses

    row = {"task": "fixed_swapping", "robots": 64, "structure": "matched", "interaction_ratio": 0.6,
           "close_pairs": 2.0, "expert_close_pairs": 1.0, "dhdt_nonpositive": 0.98, "diverged": 0}  # fmt: skip
    assert _misses(row) == "ratio>0.5, pairs, H"
    assert _misses({**row, "robots": 128}) == "pairs, H"  # 0.6 ≤ 0.7 beyond 64 robots
    assert _misses({**row, "interaction_ratio": 0.4, "close_pairs": 1.0, "dhdt_nonpositive": 0.995}) == "-"
    assert _misses({**row, "task": "flocking", "interaction_ratio": 0.2, "close_pairs": 0.0, "dhdt_nonpositive": 1.0}) == "ratio>0.15"
    assert _misses({**row, "structure": "paper", "interaction_ratio": 0.1, "close_pairs": 0.0, "diverged": 1}) == "diverged"
