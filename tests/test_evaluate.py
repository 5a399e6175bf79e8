"""``lemurs evaluate`` (and ``--scalability``, ``lemurs bench evaluate``) on tiny checkpoints.

Checkpoints are made here: a policy, a few Adam steps on expert windows, ``save_policy``;
one test trains a real two-step ``lemurs fit`` checkpoint. Horizons are a second or less.
"""

from __future__ import annotations

import hashlib
import json
import math
import warnings
from pathlib import Path

import pytest
import torch
from PIL import Image

import lemurs
import lemurs.studies.evaluate
from lemurs import training
from lemurs.checkpoints import CheckpointError, save_policy
from lemurs.studies.evaluate import EvaluationError, evaluate, evaluate_team_size
from lemurs.studies.evaluate_cli import main

HORIZON = 0.8  # seconds: 20 steps of 0.04 s


def tiny_policy(backbone: str = "self_attention", task: str = "fixed_swapping", robots: int = 4, steps: int = 3, seed: int = 0):
    """A policy after a few Adam steps on windows of expert demonstrations."""
    torch.manual_seed(seed)
    policy = lemurs.create_policy(backbone, task, robots=robots)
    generator = torch.Generator().manual_seed(0)
    state, goal = policy.task.sample_initial(8, generator)
    demonstration = policy.task.simulate_expert(state, goal, 8)  # two windows of 5 samples
    windows = torch.cat([demonstration[0:5], demonstration[4:9]], dim=1)
    goals = torch.cat([goal, goal])
    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-3)
    for _ in range(steps):
        prediction = policy.rollout(windows[0], goals, 4)
        loss = (prediction[1:] - windows[1:]).pow(2).sum((-1, -2)).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return policy.eval()


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("run") / "checkpoints" / "best.ckpt"
    save_policy(tiny_policy(), path, data_seed=0)
    return path


def test_evaluation_writes_json_markdown_pictures_and_gif(checkpoint: Path) -> None:
    before = digest(checkpoint)
    report = evaluate(checkpoint, robots=[4, 5, 12], trials=2, horizon=HORIZON, plots=True, gif=True, progress=False)
    out = checkpoint.parent.parent / "evaluation"  # <run_dir>/evaluation by default
    assert Path(report["out"]) == out
    assert digest(checkpoint) == before  # the checkpoint is only read

    stored = json.loads((out / "evaluation.json").read_text())
    assert stored["task"] == "fixed_swapping" and stored["backbone"] == "self_attention"
    assert stored["trained_robots"] == 4 and stored["parameters"] == 2208
    assert stored["settings"]["steps"] == 20 and stored["settings"]["horizon_s"] == pytest.approx(HORIZON)
    sizes = {record["robots"]: record for record in stored["team_sizes"]}
    assert sizes[5]["status"] == "skipped" and "even" in sizes[5]["reason"]
    assert "5" in stored["missing"]
    for n in (4, 12):
        record = sizes[n]
        assert record["status"] == "evaluated" and record["goal_reference"] == "robot"
        metrics = record["metrics"]
        assert set(metrics) == set(stored["definitions"])
        assert len(record["trials"]["loss_per_robot"]) == 2
        assert 0 < metrics["loss_per_robot"]["mean"] < 1e3
        assert metrics["diverged"]["mean"] == 0.0
        assert 0.0 <= metrics["energy_nonincreasing"]["mean"] <= 1.0
        assert 0.0 <= metrics["goal_reached_expert"]["mean"] <= 1.0
        assert metrics["min_distance_learned"]["mean"] > 0 and metrics["matching_residual"]["mean"] >= 0
        for who in ("learned", "expert"):  # the mean over robots never exceeds the max over robots
            means, maxima = record["trials"][f"final_distance_{who}"], record["trials"][f"final_distance_max_{who}"]
            assert all(0 <= m <= x + 1e-6 for m, x in zip(means, maxima))

    markdown = (out / "evaluation.md").read_text()
    assert "| n " in markdown and "| interaction ratio |" in markdown and "## Missing team sizes" in markdown
    assert "n = 5: task 'fixed_swapping' rejects 5 robots" in markdown

    files = stored["files"]
    assert set(files["trajectories"]) == {"4", "12"} and set(files["gif"]) == {"4", "12"}
    for name in [*files["trajectories"].values(), files["energy"], files["attention"]]:
        with Image.open(out / name) as image:
            assert image.format == "PNG" and image.size[0] > 600
    with Image.open(out / files["gif"]["12"]) as image:
        assert image.format == "GIF" and image.n_frames == 21  # every sample of 20 steps


def test_metrics_are_reproducible_and_match_a_direct_computation(checkpoint: Path) -> None:
    policy = lemurs.checkpoints.load_policy(checkpoint)
    first = evaluate_team_size(policy, 8, trials=3, steps=10, seed=3)
    second = evaluate_team_size(policy, 8, trials=3, steps=10, seed=3)
    assert first.record["trials"] == second.record["trials"]
    task = policy.task_for(8)
    state, goal = task.sample_evaluation_initial(3, torch.Generator().manual_seed(3))
    expert = task.simulate_expert(state, goal, 10)
    with torch.no_grad():
        learned = policy.rollout(state, goal, 10)
    assert torch.equal(first.expert, expert)
    assert torch.equal(first.learned, learned)
    # the metrics written out term by term (method §4), in float64 Python arithmetic
    samples, trials, robots = len(learned) - 1, 3, 8
    learned, expert, goal = learned.double().tolist(), expert.double().tolist(), goal.double().tolist()
    for trial in range(trials):
        squared = [
            sum((learned[r][trial][i][c] - expert[r][trial][i][c]) ** 2 for i in range(robots) for c in range(4))
            for r in range(1, samples + 1)
        ]
        loss = sum(squared) / samples / robots
        final = [math.dist(learned[-1][trial][i][:2], goal[trial][i][:2]) for i in range(robots)]
        closest = min(
            math.dist(learned[r][trial][i][:2], learned[r][trial][j][:2])
            for r in range(samples + 1) for i in range(robots) for j in range(i + 1, robots)
        )
        record = first.record["trials"]
        assert record["loss_per_robot"][trial] == pytest.approx(loss, rel=1e-5)
        assert record["final_distance_learned"][trial] == pytest.approx(sum(final) / robots, rel=1e-5)
        assert record["final_distance_max_learned"][trial] == pytest.approx(max(final), rel=1e-5)
        assert record["min_distance_learned"][trial] == pytest.approx(closest, rel=1e-5)


def test_metrics_of_a_policy_at_rest_against_hand_worked_values(monkeypatch: pytest.MonkeyPatch) -> None:
    """Zero weights: H = 0, u = 0, so the robots stay at their starts; the expert path is made up by hand.

    Robots start at rest at (0, 0) and (3, 4) (5 m apart); goals (0, 1) and (3, 2); the expert visits
    (0, 0.5), (3, 3) and then the goals. Per step the squared errors are 0.25 + 1 and 1 + 4, so the loss
    is (1.25 + 5) / 2 steps / 2 robots = 1.5625; learned final distances 1 and 2 (mean 1.5, max 2,
    not within 0.2 m); the expert ends on the goals; the learned pair stays 5 m apart, the expert's
    comes to √(3² + 1²) = √10 m; H stays 0, so every step is non-increasing (and dH/dt = 0) and the
    final/start ratio is undefined; v = 0 and (J − R)∇H = 0, so the matching residual is 0.

    Tracking: the robots stay, so their distances to the expert are 0.5 and 1 m at step 1, 1 and 2 m
    at step 2: mean 1.125 m. The no-interaction reference (−0.8 (p − p̄) − v, T = 0.04) keeps the
    positions at step 1 and gains v = 0.04 · 0.8 (0, 1) = (0, 0.032) and (0, −0.064), so at step 2
    it is at (0, 0.00128) and (3, 3.99744): distances 0.5, 1 then 0.99872, 1.99744, mean 1.12404 m;
    the interaction ratio is 1.125 / 1.12404 = 1.000854.
    """
    policy = lemurs.create_policy("self_attention", "fixed_swapping", robots=2)
    with torch.no_grad():
        for parameter in policy.parameters():
            parameter.zero_()

    def at(*positions):
        return torch.tensor([[[x, y, 0.0, 0.0] for x, y in positions]])

    start, goal = at((0, 0), (3, 4)), at((0, 1), (3, 2))
    expert = torch.stack([start, at((0, 0.5), (3, 3)), goal])
    monkeypatch.setattr(lemurs.studies.evaluate, "expert_rollouts", lambda task, trials, steps, seed: (start, goal, expert))
    result = evaluate_team_size(policy, 2, trials=1, steps=2)
    assert torch.equal(result.learned, torch.stack([start] * 3))
    trials = result.record["trials"]
    assert trials["loss_per_robot"] == [pytest.approx(1.5625)]
    assert trials["final_distance_learned"] == [pytest.approx(1.5)]
    assert trials["final_distance_max_learned"] == [pytest.approx(2.0)]
    assert trials["final_distance_expert"] == [0.0] and trials["final_distance_max_expert"] == [0.0]
    assert trials["goal_reached_learned"] == [0.0] and trials["goal_reached_expert"] == [1.0]
    assert trials["min_distance_learned"] == [pytest.approx(5.0)]
    assert trials["min_distance_expert"] == [pytest.approx(math.sqrt(10))]
    assert trials["close_pairs"] == [0.0] and trials["expert_close_pairs"] == [0.0]
    assert trials["tracking_error"] == [pytest.approx(1.125)]
    assert trials["reference_tracking_error"] == [pytest.approx(1.12404, abs=1e-5)]
    assert trials["interaction_ratio"] == [pytest.approx(1.125 / 1.12404, abs=1e-5)]
    record = result.record  # the headline measures at the top of the team size's entry
    assert record["interaction_ratio"] == pytest.approx(1.125 / 1.12404, abs=1e-5)
    assert (record["tracking_error"], record["close_pairs"], record["expert_close_pairs"]) == (pytest.approx(1.125), 0.0, 0.0)
    assert record["reference_tracking_error"] == pytest.approx(1.12404, abs=1e-5)
    assert trials["energy_nonincreasing"] == [1.0] and trials["energy_final_ratio"] == [None]
    assert trials["energy_rate_nonpositive"] == [1.0]
    assert trials["matching_residual"] == [0.0] and trials["diverged"] == [0.0]


def test_cli_prints_the_table_and_writes_to_out(checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    code = main([str(checkpoint), "--robots", "4", "--trials", "1", "--horizon", "0.4", "--out", str(tmp_path / "eval"), "--no-progress"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "| 4 " in printed and "wrote" in printed
    assert (tmp_path / "eval" / "evaluation.json").is_file() and (tmp_path / "eval" / "evaluation.md").is_file()


def test_fixed_size_backbone_reports_why_other_sizes_are_missing(tmp_path: Path) -> None:
    path = save_policy(tiny_policy("mlp", steps=1), tmp_path / "mlp.ckpt")
    report = evaluate(path, robots=[4, 8, 16], trials=1, horizon=0.4, progress=False, out=tmp_path / "out")
    status = {record["robots"]: record["status"] for record in report["team_sizes"]}
    assert status == {4: "evaluated", 8: "skipped", 16: "skipped"}
    assert "sized for teams of 4 robots" in report["missing"]["8"]
    markdown = (tmp_path / "out" / "evaluation.md").read_text()
    assert "n = 16: backbone 'mlp' has weights sized for teams of 4 robots" in markdown
    # its own size is added when it is not listed
    report = evaluate(path, robots=[8], trials=1, horizon=0.4, progress=False, write=False)
    assert [r["robots"] for r in report["team_sizes"] if r["status"] == "evaluated"] == [4]
    assert any("n = 4 added" in note for note in report["notes"])


def test_flocking_goal_is_the_centroid_at_the_origin() -> None:
    torch.manual_seed(0)
    policy = lemurs.create_policy("self_attention", "flocking", robots=4)
    report = evaluate(policy, robots=[4], trials=2, horizon=0.2, progress=False, write=False)
    record = report["team_sizes"][0]
    assert record["goal_reference"] == "centroid"
    assert any("origin" in note for note in report["notes"])
    # reached = the expert team's final centroid within 0.2 m of the origin, per trial
    result = evaluate_team_size(policy, 4, trials=2, steps=5)
    centroid = result.expert[-1, :, :, :2].double().mean(dim=1)
    reached = [float(math.hypot(*c.tolist()) <= 0.2) for c in centroid]
    assert result.record["trials"]["goal_reached_expert"] == reached
    assert record["metrics"]["goal_reached_expert"]["mean"] == pytest.approx(sum(reached) / 2)


def test_task_options_change_the_evaluation_starts_only_for_this_evaluation(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    torch.manual_seed(0)
    policy = lemurs.create_policy("self_attention", "flocking", robots=4)
    spread = evaluate(
        policy, robots=[16], trials=2, horizon=0.08, progress=False, write=False,
        task_options={"evaluation_spread": "density"},
    )
    assert spread["task_config"]["evaluation_spread"] == "density"
    assert policy.task.evaluation_spread == "release"  # the caller's policy keeps its task
    release = evaluate(policy, robots=[16], trials=2, horizon=0.08, progress=False, write=False)
    # the same seeded draws scaled by sqrt(16 / 4) = 2: robots start twice as far apart, and
    # in 2 steps from rest (moving T² u) the closest pair stays about twice as far apart
    closest_spread = spread["team_sizes"][0]["metrics"]["min_distance_expert"]["mean"]
    closest_release = release["team_sizes"][0]["metrics"]["min_distance_expert"]["mean"]
    assert 1.7 < closest_spread / closest_release < 2.3
    with pytest.raises(EvaluationError, match="unknown task option.*spread.*valid options: .*evaluation_spread"):
        evaluate(policy, robots=[4], trials=1, horizon=0.08, progress=False, write=False, task_options={"spread": 1})
    with pytest.raises(EvaluationError, match="valid choices: release, density"):
        evaluate(policy, robots=[4], trials=1, horizon=0.08, progress=False, write=False, task_options={"evaluation_spread": "wide"})
    path = tmp_path / "flock" / "checkpoints" / "best.ckpt"
    save_policy(policy, path, data_seed=0)
    out = tmp_path / "spread"
    assert main([str(path), "--robots", "8", "--trials", "1", "--horizon", "0.08", "--task-option", "evaluation_spread=density", "--out", str(out), "--no-progress"]) == 0
    assert "evaluation_spread density" in (out / "evaluation.md").read_text()
    assert main([str(path), "--task-option", "evaluation_spread", "--no-progress"]) == 2
    assert "NAME=VALUE" in capsys.readouterr().err


def test_crowded_starts_are_counted_and_warned_of() -> None:
    torch.manual_seed(0)
    policy = lemurs.create_policy("self_attention", "flocking", robots=4)
    task = policy.task_for(100)
    state, _ = task.sample_evaluation_initial(2, torch.Generator().manual_seed(0))
    distance = torch.cdist(state[..., :2], state[..., :2])
    brute_force = ((distance < 1.2).sum().item() - 200) / 200  # every ordered pair in range, self excluded
    assert lemurs.studies.evaluate.start_neighbours(task, state) == pytest.approx(brute_force)
    assert brute_force > 64  # N(0, 0.5²) starts: about 3/4 of the team in range
    with pytest.warns(UserWarning, match=r"n = 100: each robot starts with \d+ neighbours.*evaluation_spread=density"):
        crowded = evaluate_team_size(policy, 100, trials=2, steps=1)
    assert crowded.record["start_neighbours"] == pytest.approx(brute_force, abs=1e-3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # σ = 2.5 m: about 6 neighbours, no warning
        spread = evaluate(
            policy, robots=[100], trials=2, horizon=0.04, progress=False, write=False,
            task_options={"evaluation_spread": "density"},
        )
    assert spread["team_sizes"][0]["start_neighbours"] < 10


def test_task_mismatch_is_a_clear_error(checkpoint: Path, capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(EvaluationError, match="trained on task 'fixed_swapping', not 'flocking'"):
        evaluate(checkpoint, task="flocking", write=False, progress=False)
    with pytest.raises(EvaluationError, match="valid tasks: .*fixed_swapping"):
        evaluate(checkpoint, task="swaping", write=False, progress=False)
    assert main([str(checkpoint), "--task", "flocking", "--no-progress"]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "not 'flocking'" in error


def test_checkpoints_with_a_removed_option_load_when_it_was_off(tmp_path: Path) -> None:
    from lemurs.checkpoints import REMOVED_OPTIONS, load_policy

    path = tmp_path / "policy.ckpt"
    save_policy(lemurs.create_policy("self_attention", "fixed_swapping", robots=4), path)
    stored = torch.load(path, weights_only=False)
    for option in REMOVED_OPTIONS:
        stored["hyper_parameters"]["policy_config"][option] = None
    torch.save(stored, path)
    assert load_policy(path).config["backbone"] == "self_attention"
    stored["hyper_parameters"]["policy_config"][REMOVED_OPTIONS[0]] = 4.0
    torch.save(stored, path)
    with pytest.raises(CheckpointError, match=f"trained with {REMOVED_OPTIONS[0]}, an option lemurs no longer has"):
        load_policy(path)


def test_missing_and_corrupt_checkpoints_are_clear_errors(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    missing = tmp_path / "nothing.ckpt"
    with pytest.raises(CheckpointError, match="does not exist"):
        evaluate(missing)
    assert main([str(missing)]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "does not exist" in error

    corrupt = tmp_path / "run" / "checkpoints" / "best.ckpt"
    corrupt.parent.mkdir(parents=True)
    corrupt.write_bytes(b"not a checkpoint \x00\x01")
    with pytest.raises(CheckpointError, match="could not be read"):
        evaluate(corrupt)
    assert main([str(corrupt), "--plots"]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "could not be read" in error
    assert corrupt.read_bytes() == b"not a checkpoint \x00\x01"  # left as it was
    assert not (tmp_path / "run" / "evaluation").exists()


def test_bad_options_are_clear_errors(checkpoint: Path, capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(EvaluationError, match="trials must be a positive integer"):
        evaluate(checkpoint, trials=0, write=False)
    with pytest.raises(EvaluationError, match="horizon must be a positive number"):
        evaluate(checkpoint, horizon=-1.0, write=False)
    with pytest.raises(EvaluationError, match="valid choices: auto, robot, centroid"):
        evaluate(checkpoint, goal_reference="nearest", write=False)
    assert main([str(checkpoint), "--goal-reference", "nearest"]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "invalid choice" in error
    before = digest(checkpoint)
    assert main([str(checkpoint), "--out", str(checkpoint), "--trials", "1", "--horizon", "0.2"]) == 2  # --out is a file
    assert "is not a folder" in capsys.readouterr().err
    assert digest(checkpoint) == before


def test_scalability_over_a_sweep_directory(tmp_path: Path) -> None:
    from lemurs.studies.scalability import scalability

    sweep = tmp_path / "sweep"
    entries = []
    for seed, robots in ((0, 4), (1, 4), (0, 6)):
        name = f"fixed_swapping-self_attention-s{seed}-robots{robots}"
        policy = tiny_policy(robots=robots, steps=1, seed=seed)
        save_policy(policy, sweep / "runs" / name / "checkpoints" / "best.ckpt", data_seed=0)
        entries.append({"name": name, "task": "fixed_swapping", "backbone": "self_attention", "seed": seed,
                        "status": "completed", "run_dir": str(sweep / "runs" / name)})
    entries.append({"name": "fixed_swapping-self_attention-s1-robots6", "task": "fixed_swapping",
                    "backbone": "self_attention", "seed": 1, "status": "failed",
                    "run_dir": str(sweep / "runs" / "fixed_swapping-self_attention-s1-robots6")})
    (sweep / "index.json").write_text(json.dumps({"name": "tiny", "runs": entries}))

    result = scalability(sweep, robots=[4, 6, 7], trials=2, horizon=1.6, progress=False)  # the pair terms act by 1.6 s
    out = sweep / "scalability"
    for name in ("scalability.json", "scalability.csv", "scalability.md", "scalability.png"):
        assert (out / name).is_file(), name
    rows = {(row["train_robots"], row["robots"]): row for row in result["rows"]}
    assert set(rows) == {(4, 4), (4, 6), (6, 4), (6, 6)}  # n = 7 is odd: skipped
    assert rows[(4, 6)]["runs"] == 2 and rows[(6, 4)]["runs"] == 1
    losses = [run["team_sizes"]["6"]["loss_per_robot"] for run in result["runs"] if run["train_robots"] == 4]
    assert rows[(4, 6)]["loss_per_robot_mean"] == pytest.approx(sum(losses) / 2)
    assert rows[(4, 6)]["loss_per_robot_std"] == pytest.approx(abs(losses[0] - losses[1]) / math.sqrt(2))
    assert "status: failed" in result["missing"]["fixed_swapping-self_attention-s1-robots6"]
    assert all("7" in reasons for reasons in result["skipped_team_sizes"].values())
    markdown = (out / "scalability.md").read_text()
    assert "## fixed_swapping (self_attention)" in markdown and "n = 6" in markdown
    assert markdown.index("interaction ratio:") < markdown.index("test loss / n:")  # the headline first
    ratios = [run["team_sizes"]["6"]["interaction_ratio"] for run in result["runs"] if run["train_robots"] == 4]
    assert rows[(4, 6)]["interaction_ratio_mean"] == pytest.approx(sum(ratios) / 2)
    assert (out / "scalability.csv").read_text().splitlines()[0].startswith("task,backbone,train_robots,robots,runs")
    for entry in entries[:3]:
        assert (Path(entry["run_dir"]) / "evaluation" / "evaluation.json").is_file()
    again = scalability(sweep, robots=[4, 6], trials=2, horizon=1.6, progress=False)
    assert len(again["reused_evaluations"]) == 3  # same checkpoints and settings: not recomputed
    assert again["rows"] == [row for row in result["rows"] if row["robots"] != 7]
    seed_zero = scalability(sweep, robots=[4, 6], trials=2, horizon=1.6, progress=False, only="*-s0-*")
    assert sorted(run["name"] for run in seed_zero["runs"]) == [entries[0]["name"], entries[2]["name"]]
    assert seed_zero["missing"] == {} and seed_zero["settings"]["only"] == "*-s0-*"
    assert {(row["train_robots"], row["runs"]) for row in seed_zero["rows"]} == {(4, 1), (6, 1)}
    with pytest.raises(EvaluationError, match="matches --only"):
        scalability(sweep, robots=[4], trials=2, horizon=1.6, progress=False, only="*-s9-*")


def test_cli_scalability_of_something_that_is_not_a_sweep(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["--scalability", str(tmp_path), "--no-progress"]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "is not a sweep directory" in error


def test_real_fit_checkpoint(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("WANDB_MODE", "disabled")
    config = Path(__file__).resolve().parents[1] / "configs" / "quickstart.yaml"
    summary = training.fit([
        "--config", str(config), "--trainer.max_steps", "2", "--trainer.val_check_interval", "2",
        "--data.trajectories", "4", "--data.samples", "20", "--data.batch_size", "4", "--data.eval_windows", "4",
        "--trainer.enable_progress_bar", "false", "--run_root", str(tmp_path), "--wandb_mode", "disabled",
        "--tuning.steps", "0",
    ])
    best = Path(summary["run_dir"]) / "checkpoints" / "best.ckpt"
    report = evaluate(best, robots=[4, 6], trials=2, horizon=0.4, progress=False)
    assert Path(report["out"]) == Path(summary["run_dir"]) / "evaluation"
    assert (Path(summary["run_dir"]) / "evaluation" / "evaluation.json").is_file()
    assert report["checkpoint_metadata"]["robots"] == 4 and report["settings"]["steps"] == 10
    assert [r["status"] for r in report["team_sizes"]] == ["evaluated", "evaluated"]
    assert (Path(summary["run_dir"]) / "summary.json").is_file()  # the run's own files stay


def test_bench_evaluate_smoke(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from lemurs.bench import main as bench

    output = tmp_path / "bench.json"
    code = bench(["evaluate", "--in-process", "--robots", "6", "--trials", "2", "--steps", "5", "--repeats", "1",
                  "--tasks", "fixed_swapping", "--json", str(output)])
    assert code == 0
    rows = json.loads(output.read_text())["rows"]
    assert len(rows) == 1 and rows[0]["robots"] == 6 and rows[0]["seconds"] > 0 and rows[0]["peak_rss_mb"] > 0
    assert "seconds_per_trial" in capsys.readouterr().out


def test_help_says_which_checkpoint_a_run_folder_means(capsys: pytest.CaptureFixture) -> None:
    """A run folder is read as its tuned.ckpt where it has one (lemurs.checkpoints.run_policy_checkpoint)."""
    try:
        main(["--help"])
    except SystemExit:  # argparse's own --help
        pass
    text = " ".join(capsys.readouterr().out.split())
    assert "a run directory (its checkpoints/tuned.ckpt where the run was tuned, else best.ckpt)" in text
