"""Training with Lightning: the loss, the run directory, checkpoints, resume, logging, failures.

Runs are tiny (4 trajectories of 20 samples, batches of 8 windows, a few steps) so that the
in-process runs take about a second each; the SIGKILL resume and the two-process DDP run are
real subprocesses of ``python -m lemurs.cli fit``.
"""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import struct
import subprocess
import sys
import time
import typing
from pathlib import Path

import pytest
import torch

import lemurs
from lemurs import head
from lemurs.checkpoints import load_policy, read_checkpoint
from lemurs.training.loggers import StepRowWriter, resolve_wandb_mode
from lemurs.training import (
    SUMMARY_KEYS,
    ConfigError,
    LemursModule,
    TrainingDiverged,
    cli_main,
    fit,
    resolve_fit_run,
    run,
    window_loss,
)

REPOSITORY = Path(__file__).resolve().parents[1]
BASE = REPOSITORY / "configs" / "base.yaml"


def tiny(tmp_path: Path, *extra: str, steps: int = 6, name: str | None = None, wandb: str = "disabled") -> list[str]:
    """``lemurs fit`` arguments for a run of a few steps on a tiny dataset."""
    arguments = [
        "--config", str(BASE),
        "--run_root", str(tmp_path / "runs"),
        "--wandb_mode", wandb,
        "--data.cache_dir", str(tmp_path / "data"),
        "--data.trajectories", "4",
        "--data.samples", "20",
        "--data.batch_size", "8",
        "--data.eval_windows", "12",
        "--data.resample_every", "2",
        "--trainer.max_steps", str(steps),
        "--trainer.val_check_interval", "3",
        "--checkpoint_every", "2",
        "--trainer.enable_progress_bar", "false",
        "--trainer.enable_model_summary", "false",
    ]  # fmt: skip
    if name is not None:
        arguments += ["--run_name", name]
    return arguments + list(extra)


def read_metrics(run_dir: Path) -> list[dict[str, str]]:
    return read_metrics_file(run_dir / "metrics.csv")


def read_metrics_file(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def column(rows: list[dict[str, str]], key: str) -> list[float]:
    return [float(row[key]) for row in rows if row.get(key) not in (None, "")]


def steps_of(rows: list[dict[str, str]]) -> list[int]:
    return [int(row["step"]) for row in rows]


def complete_steps(run_dir: Path) -> list[int]:
    """Steps of the rows of a metrics file another process may be appending to (or was killed in)."""
    steps = []
    for row in read_metrics(run_dir):
        if None not in row.values() and (row.get("step") or "").isdigit():
            steps.append(int(row["step"]))
    return steps


def controls(policy: torch.nn.Module, seed: int = 3) -> torch.Tensor:
    task = lemurs.create_task("fixed_swapping", robots=4)
    state, goal = task.sample_initial(5, torch.Generator().manual_seed(seed))
    with torch.no_grad():
        return policy.control(state + 0.1, goal)


# ---------------------------------------------------------------------------------------
# The loss and the module
# ---------------------------------------------------------------------------------------


def test_window_loss_is_the_mean_squared_state_error_of_euler_rollouts() -> None:
    torch.manual_seed(0)
    policy = lemurs.create_policy("self_attention", "fixed_swapping", robots=4)
    task = policy.task
    state, goal = task.sample_initial(3, torch.Generator().manual_seed(1))
    trajectory = task.simulate_expert(state, goal, steps=4)  # a window of 5 samples
    loss, prediction = window_loss(policy, trajectory, goal)
    assert prediction.shape == trajectory.shape == (5, 3, 4, 4)
    # method §4 by hand: explicit Euler steps of the robots' dynamics driven by the policy
    current, expected = trajectory[0], []
    for sample in range(1, 5):
        current = current + task.step * policy.vector_field(current, goal)
        expected.append((current - trajectory[sample]).pow(2).sum(dim=(-1, -2)))  # [batch]
    torch.testing.assert_close(loss, torch.stack(expected).mean(), rtol=1e-5, atol=1e-7)
    assert loss.requires_grad
    with pytest.raises(ValueError, match="at least 2 samples"):
        window_loss(policy, trajectory[:1], goal)
    with pytest.raises(ValueError, match=r"\[window, batch, robots, 4\]"):
        window_loss(policy, trajectory[0], goal)


def test_module_stores_the_policy_config_and_its_choices_match_the_head() -> None:
    module = LemursModule(backbone="self_attention", task="time_varying_swapping", robots=6, step=0.05)
    assert module.hparams["policy_config"] == module.policy.config
    assert module.policy.task.num_robots == 6 and module.policy.task.step == 0.05
    rebuilt = lemurs.create_policy(**module.hparams["policy_config"])
    assert rebuilt.num_parameters() == module.policy.num_parameters() == 2208
    hints = typing.get_type_hints(LemursModule.__init__)
    assert set(typing.get_args(hints["dynamics"])) == set(head.DYNAMICS)
    assert set(typing.get_args(hints["solver"])) == set(head.SOLVERS)
    j_forms = [arg for arg in typing.get_args(hints["j_form"]) if arg is not type(None)]
    assert set(typing.get_args(j_forms[0])) == set(head.J_FORMS)


# ---------------------------------------------------------------------------------------
# A training run and its directory
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory):
    """One offline-wandb run of 7 steps (validation at steps 3, 6 and the last one)."""
    tmp_path = tmp_path_factory.mktemp("trained")
    cli = run(["fit", *tiny(tmp_path, steps=7, wandb="offline")])
    return cli, tmp_path


def test_run_directory_layout_and_summary(trained) -> None:
    cli, tmp_path = trained
    run_dir = tmp_path / "runs" / "fixed_swapping-self_attention-s0"
    assert cli.run_directory.path == run_dir
    for name in ("config.yaml", "metrics.csv", "summary.json", "checkpoints/last.ckpt", "checkpoints/best.ckpt"):
        assert (run_dir / name).is_file(), name
    assert list((run_dir / "wandb").glob("offline-run-*"))
    summary = json.loads((run_dir / "summary.json").read_text())
    assert tuple(summary) == SUMMARY_KEYS
    assert summary == cli.summary
    assert summary["status"] == "completed" and summary["error"] is None
    assert summary["steps"] == 7 and summary["parameters"] == 2208
    assert (summary["task"], summary["backbone"], summary["robots"]) == ("fixed_swapping", "self_attention", 4)
    assert (summary["seed"], summary["data_seed"]) == (0, 0)
    assert summary["run_dir"] == str(run_dir) and summary["wall_time_s"] > 0
    config = (run_dir / "config.yaml").read_text()
    assert "backbone: self_attention" in config and "max_steps: 7" in config


def test_metrics_csv_has_one_row_per_step_and_the_validation_losses(trained) -> None:
    cli, tmp_path = trained
    run_dir = cli.run_directory.path
    rows = read_metrics(run_dir)
    assert steps_of(rows) == list(range(7))  # one row per step, steps 0 … max_steps − 1
    assert {"step", "train_loss", "val_loss", "val_loss_per_robot", "untrained_val_loss"} <= set(rows[0])
    assert len(column(rows, "train_loss")) == 7
    validated = [int(row["step"]) for row in rows if row["val_loss"]]
    assert validated == [2, 5, 6]  # every 3 steps and once more at the end
    val = column(rows, "val_loss")
    per_robot = column(rows, "val_loss_per_robot")
    torch.testing.assert_close(torch.tensor(per_robot), torch.tensor(val) / 4)
    summary = cli.summary
    assert summary["untrained_val_loss"] == pytest.approx(float(rows[0]["untrained_val_loss"]))
    assert summary["final_val_loss"] == pytest.approx(val[-1])
    assert summary["best_val_loss"] == pytest.approx(min(val))
    assert summary["final_val_loss"] < summary["untrained_val_loss"]  # it learns


def test_checkpoint_alone_rebuilds_the_trained_policy(trained) -> None:
    cli, _ = trained
    last = cli.run_directory.path / "checkpoints" / "last.ckpt"
    checkpoint = read_checkpoint(last)
    assert checkpoint["global_step"] == 7
    assert checkpoint["hyper_parameters"]["policy_config"] == cli.model.policy.config
    assert all(key.startswith("policy.") for key in checkpoint["state_dict"])
    policy = load_policy(last)
    torch.testing.assert_close(controls(policy), controls(cli.model.policy.eval()), rtol=0, atol=0)
    best = load_policy(cli.run_directory.path / "checkpoints" / "best.ckpt")
    assert best.config == cli.model.policy.config
    module = LemursModule.load_from_checkpoint(last)  # Lightning's own way works as well
    torch.testing.assert_close(controls(module.policy.eval()), controls(policy), rtol=0, atol=0)


def test_wandb_offline_run_records_group_name_and_full_config(trained) -> None:
    cli, _ = trained
    import wandb

    assert wandb.run is None  # the run was finished
    (run_file,) = (cli.run_directory.path / "wandb").glob("offline-run-*/run-*.wandb")
    run_record, config = read_wandb_run(run_file)
    assert run_record.run_group == "fixed_swapping/self_attention"
    assert run_record.display_name == "fixed_swapping-self_attention-s0"
    assert run_record.job_type == "train"
    assert set(run_record.tags) == {"fixed_swapping", "self_attention", "n=4"}
    assert config["parameters"] == 2208 and config["seed"] == 0 and config["data_seed"] == 0
    full = config["config"]
    assert full["model"]["backbone"] == "self_attention" and full["trainer"]["max_steps"] == 7
    assert full["data"]["trajectories"] == 4 and full["run_name"] == "fixed_swapping-self_attention-s0"


#: Seconds to wait for wandb's service to write a finished run's transaction log.
WANDB_WRITE_TIMEOUT = 60.0


def wandb_records(path: Path) -> list:
    """The ``wandb_internal_pb2.Record`` protobufs of an offline ``run-*.wandb`` file, once it
    holds the run's ``exit`` record.

    ``run.finish()`` can return before wandb's service process has written the log (seen: the
    7-byte header alone right after ``fit`` returned, the full log a moment later), so this
    reads again until the exit record is there, for at most :data:`WANDB_WRITE_TIMEOUT` s.
    """
    deadline = time.monotonic() + WANDB_WRITE_TIMEOUT
    while True:
        records = _wandb_log_records(path)
        if any(record.WhichOneof("record_type") == "exit" for record in records):
            return records
        assert time.monotonic() < deadline, f"no exit record in {path} after {WANDB_WRITE_TIMEOUT:.0f} s ({path.stat().st_size} bytes)"
        time.sleep(0.1)


def _wandb_log_records(path: Path) -> list:
    """Parse the file as it is now. It is a LevelDB-style log (7-byte file header; 32 KiB
    blocks of records with a 7-byte header: checksum, little-endian length, type
    full/first/middle/last)."""
    from wandb.proto import wandb_internal_pb2

    data = path.read_bytes()
    block, position, pending, records = 32768, 7, b"", []
    while position + 7 <= len(data):
        left = block - position % block
        if left < 7:
            position += left
            continue
        _, length, kind = struct.unpack("<IHB", data[position : position + 7])
        if length == 0 and kind == 0:
            position += left
            continue
        chunk = data[position + 7 : position + 7 + length]
        position += 7 + length
        if kind == 1:
            records.append(chunk)
        elif kind == 2:
            pending = chunk
        elif kind == 3:
            pending += chunk
        elif kind == 4:
            records.append(pending + chunk)
    parsed = []
    for raw in records:
        record = wandb_internal_pb2.Record()
        record.ParseFromString(raw)
        parsed.append(record)
    return parsed


def read_wandb_run(path: Path):
    """The run record and the merged config of an offline ``run-*.wandb`` file (group and name
    live in the ``run`` record)."""
    run_record, config = None, {}
    for record in wandb_records(path):
        kind = record.WhichOneof("record_type")
        if kind == "run":
            run_record = record.run
            config.update({item.key: json.loads(item.value_json) for item in record.run.config.update})
        elif kind == "config":
            config.update({item.key: json.loads(item.value_json) for item in record.config.update})
    assert run_record is not None, f"no run record in {path}"
    return run_record, config


def test_validate_and_test_reproduce_the_best_validation_loss(trained) -> None:
    cli, tmp_path = trained
    best = cli.run_directory.path / "checkpoints" / "best.ckpt"
    for subcommand in ("validate", "test"):
        evaluation = run([subcommand, *tiny(tmp_path), "--ckpt_path", str(best)])
        results = json.loads((evaluation.run_directory.path / "results.json").read_text())
        assert evaluation.run_directory.path.name == f"fixed_swapping-self_attention-s0-{subcommand}"
        assert results["status"] == "completed" and results["checkpoint"] == str(best)
        metric = "val_loss" if subcommand == "validate" else "test_loss"
        assert results["metrics"][metric] == pytest.approx(cli.summary["best_val_loss"], rel=1e-5)
        assert results["metrics"][f"{metric}_per_robot"] == pytest.approx(results["metrics"][metric] / 4)
        assert (evaluation.run_directory.path / "metrics.csv").is_file()


def test_same_seeds_give_the_same_loss_curve_and_seeds_are_separate(trained) -> None:
    cli, first_tmp = trained
    reference = column(read_metrics(cli.run_directory.path), "train_loss")
    again = fit(tiny(first_tmp, steps=7, name="again"))
    assert again["run_dir"].endswith("again")
    assert column(read_metrics(Path(again["run_dir"])), "train_loss") == reference
    other_seed = fit(tiny(first_tmp, "--seed_everything", "1", steps=7))
    assert Path(other_seed["run_dir"]).name == "fixed_swapping-self_attention-s1"
    other_curve = column(read_metrics(Path(other_seed["run_dir"])), "train_loss")
    assert other_curve != reference and other_seed["seed"] == 1 and other_seed["data_seed"] == 0
    # the data seed is separate: the same dataset (one cache entry) for both training seeds
    assert len(list((first_tmp / "data").iterdir())) == 1
    other_data = fit(tiny(first_tmp, "--data.data_seed", "5", steps=2, name="data5"))
    assert other_data["data_seed"] == 5 and other_data["seed"] == 0
    assert len(list((first_tmp / "data").iterdir())) == 2


def test_an_existing_run_directory_is_never_overwritten(trained) -> None:
    cli, tmp_path = trained
    summary = fit(tiny(tmp_path, steps=1))
    assert Path(summary["run_dir"]).name == "fixed_swapping-self_attention-s0-2"
    assert json.loads((cli.run_directory.path / "summary.json").read_text())["steps"] == 7


# ---------------------------------------------------------------------------------------
# Failures
# ---------------------------------------------------------------------------------------


def _nan_after(monkeypatch: pytest.MonkeyPatch, step: int) -> None:
    original = LemursModule.compute_loss

    def compute_loss(self, batch, training=False):
        loss, prediction = original(self, batch, training)
        if self.training and self.global_step >= step:
            loss = loss * float("nan")
        return loss, prediction

    monkeypatch.setattr(LemursModule, "compute_loss", compute_loss)


def test_nan_loss_stops_the_run_and_keeps_checkpoint_and_metrics(tmp_path: Path, monkeypatch) -> None:
    _nan_after(monkeypatch, 5)
    with pytest.raises(TrainingDiverged, match="at step 5: non-finite training loss") as caught:
        fit(tiny(tmp_path, steps=20))
    assert caught.value.step == 5
    run_dir = tmp_path / "runs" / "fixed_swapping-self_attention-s0"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "failed" and "diverged at step 5" in summary["error"]
    assert summary["steps"] == 5
    last = run_dir / "checkpoints" / "last.ckpt"
    assert read_checkpoint(last)["global_step"] == 4  # the last checkpoint before the failure
    assert all(torch.isfinite(p).all() for p in load_policy(last).parameters())
    assert steps_of(read_metrics(run_dir)) == list(range(5))  # the metrics so far are kept
    # the same through fit(raise_on_failure=False) and the command line (one line, exit 1)
    failed = fit(tiny(tmp_path, steps=20), raise_on_failure=False)
    assert failed["status"] == "failed" and failed["run_dir"].endswith("-2")


def test_cli_reports_divergence_in_one_line(tmp_path: Path, monkeypatch, capsys) -> None:
    _nan_after(monkeypatch, 1)
    code = cli_main(["fit", *tiny(tmp_path, steps=4)])
    assert code == 1
    error = capsys.readouterr().err
    message = error.strip().splitlines()[-1]
    assert message.startswith("lemurs fit: training diverged at step 1: non-finite training loss")
    assert "kept in" in message and "Traceback" not in error


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--model.nonsense", "1"], "nonsense"),
        (["--model.backbone", "transformerish"], "unknown backbone 'transformerish'; valid backbones: "),
        (["--data.task", "herding"], "unknown task 'herding'; valid tasks: " + ", ".join(lemurs.list_tasks())),
        (["--trainer.max_steps", "many"], "max_steps"),
        (["--model.lr", "fast"], "lr"),
        (["--model.solver", "rk45"], "solver"),
        (["--model.backbone_options", "{hidden: 3}"], "cannot build a policy"),
        (["--data.robots", "5"], "robots must be even"),
        (["--trainer.inference_mode", "true"], "inference_mode must be false"),
        (["--trainer.enable_checkpointing", "false"], "enable_checkpointing must not be false"),
        (["--data.window", "30"], "the data config is invalid: window (30) is longer than the trajectories"),
    ],
)
def test_bad_config_fails_before_any_work(tmp_path: Path, extra: list[str], message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)) as caught:
        fit(tiny(tmp_path, *extra))
    if "backbone" in message and "valid" in message:
        assert "self_attention" in str(caught.value)
    assert not (tmp_path / "data").exists() or not any((tmp_path / "data").iterdir())  # no dataset
    assert not list(tmp_path.glob("runs/*/checkpoints"))  # no run started
    assert not list(tmp_path.glob("runs/*"))


def test_cli_exit_code_for_a_bad_config(tmp_path: Path, capsys) -> None:
    assert cli_main(["fit", *tiny(tmp_path, "--model.backbone", "nope")]) == 2
    error = capsys.readouterr().err
    assert "lemurs fit: error: unknown backbone 'nope'; valid backbones:" in error and "self_attention" in error


def test_print_config_prints_the_stacked_resolved_config(tmp_path: Path, capsys) -> None:
    experiment = REPOSITORY / "configs" / "experiments" / "flocking-self_attention.yaml"
    with pytest.raises(SystemExit) as caught:
        cli_main(["fit", "--config", str(BASE), "--config", str(experiment), "--model.lr", "0.01", "--print_config"])
    assert caught.value.code == 0
    printed = capsys.readouterr().out
    assert "task: flocking" in printed and "lr: 0.01" in printed and "max_steps: 10000" in printed


# ---------------------------------------------------------------------------------------
# Run-directory rules, the CSV writer, wandb modes (unit level)
# ---------------------------------------------------------------------------------------


def test_resolve_fit_run_rules(tmp_path: Path) -> None:
    first = resolve_fit_run(tmp_path, "run", None)
    assert first.path == tmp_path / "run" and not first.resumed and first.checkpoint is None
    assert resolve_fit_run(tmp_path, "run", None).path == tmp_path / "run-2"
    assert resolve_fit_run(tmp_path, "run", None).path == tmp_path / "run-3"
    # 'last' without a checkpoint restarts the directory from step 0 (nothing else is made)
    with pytest.warns(UserWarning, match="does not exist"):
        restart = resolve_fit_run(tmp_path, "run", "last")
    assert restart.path == tmp_path / "run" and restart.resumed and restart.resume_step == 0
    with pytest.raises(ConfigError, match="no such checkpoint"):
        resolve_fit_run(tmp_path, "run", str(tmp_path / "missing.ckpt"))
    with pytest.raises(ConfigError, match="not supported"):
        resolve_fit_run(tmp_path, "run", "best")
    with pytest.raises(ConfigError, match="plain directory name"):
        resolve_fit_run(tmp_path, "../escape", None)
    # 'last' with a checkpoint, and a checkpoint path inside the run, resume it
    (tmp_path / "run" / "checkpoints").mkdir()
    torch.save({"global_step": 42}, tmp_path / "run" / "checkpoints" / "last.ckpt")
    (tmp_path / "run" / "config.yaml").write_text("x: 1\n")
    resumed = resolve_fit_run(tmp_path, "run", "last")
    assert resumed.resumed and resumed.resume_step == 42 and resumed.config_name == "config-resume-1.yaml"
    inside = resolve_fit_run(tmp_path, "run", str(tmp_path / "run" / "checkpoints" / "last.ckpt"))
    assert inside.path == tmp_path / "run" and inside.resumed
    (tmp_path / "broken.ckpt").write_bytes(b"not a checkpoint")
    with pytest.raises(ConfigError, match="could not be read"):
        resolve_fit_run(tmp_path, "other", str(tmp_path / "broken.ckpt"))
    assert not (tmp_path / "other").exists()


def test_step_row_writer_merges_steps_and_resumes_without_losing_rows(tmp_path: Path) -> None:
    writer = StepRowWriter(str(tmp_path))
    writer.log_metrics({"train_loss": 1.0}, step=0)
    writer.log_metrics({"untrained": 9.0}, step=0)
    writer.log_metrics({"train_loss": 0.9}, step=1)
    writer.save()  # the rows of finished steps are on disk; step 1 is still open
    assert steps_of(read_metrics(tmp_path)) == [0]
    writer.log_metrics({"val_loss": 0.5}, step=1)
    writer.log_metrics({"train_loss": 0.8}, step=2)
    writer.log_metrics({"train_loss": 0.7}, step=3)
    writer.save(include_pending=True)
    rows = read_metrics(tmp_path)
    assert steps_of(rows) == [0, 1, 2, 3] and rows[0]["untrained"] == "9.0" and rows[1]["val_loss"] == "0.5"
    with open(tmp_path / "metrics.csv", "a") as handle:
        handle.write("0.6,4")  # a line cut short by a kill
    with pytest.raises(FileExistsError):
        StepRowWriter(str(tmp_path))  # a fresh run never takes over another run's metrics
    resumed = StepRowWriter(str(tmp_path), keep_before_step=2)
    assert steps_of(read_metrics(tmp_path)) == [0, 1]
    backup = tmp_path / "metrics-before-resume-2.csv"
    assert backup.is_file() and "0.7" in backup.read_text()  # nothing is thrown away
    resumed.log_metrics({"train_loss": 0.75}, step=2)
    resumed.save(include_pending=True)
    assert steps_of(read_metrics(tmp_path)) == [0, 1, 2]


def test_wandb_mode_is_offline_unless_asked(monkeypatch) -> None:
    monkeypatch.delenv("WANDB_MODE", raising=False)
    assert resolve_wandb_mode() == "offline"
    monkeypatch.setenv("WANDB_MODE", "disabled")
    assert resolve_wandb_mode() == "disabled"
    assert resolve_wandb_mode("offline") == "offline"  # the option wins over the environment
    monkeypatch.setenv("WANDB_MODE", "dryrun")
    assert resolve_wandb_mode() == "offline"
    monkeypatch.setenv("WANDB_MODE", "loud")
    with pytest.raises(ValueError, match="valid modes: offline, online, disabled"):
        resolve_wandb_mode()


# ---------------------------------------------------------------------------------------
# Real processes: SIGKILL + resume, two-process DDP
# ---------------------------------------------------------------------------------------


def _environment(tmp_path: Path) -> dict[str, str]:
    environment = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", WANDB_MODE="disabled")
    environment["LEMURS_DATA_DIR"] = str(tmp_path / "data")
    environment.pop("LEMURS_RUN", None)
    return environment


def _fit_command(arguments: list[str]) -> list[str]:
    return [sys.executable, "-m", "lemurs.cli", "fit", *arguments]


def test_sigkill_mid_training_then_resume_from_last_checkpoint(tmp_path: Path) -> None:
    steps = 90
    arguments = tiny(tmp_path, "--checkpoint_every", "10", "--trainer.val_check_interval", "25", steps=steps)
    run_dir = tmp_path / "runs" / "fixed_swapping-self_attention-s0"
    last = run_dir / "checkpoints" / "last.ckpt"
    log = open(tmp_path / "first.log", "w")
    process = subprocess.Popen(_fit_command(arguments), env=_environment(tmp_path), stdout=log, stderr=log, cwd=tmp_path)
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and process.poll() is None:
            if last.is_file() and (run_dir / "metrics.csv").is_file():
                checkpointed = read_checkpoint(last)["global_step"]
                if max(complete_steps(run_dir) or [0]) >= checkpointed + 3:
                    break
            time.sleep(0.05)
        assert process.poll() is None, f"the run ended before it could be killed:\n{(tmp_path / 'first.log').read_text()}"
        os.kill(process.pid, signal.SIGKILL)
        process.wait(30)
    finally:
        if process.poll() is None:
            process.kill()
        log.close()
    killed_at = max(complete_steps(run_dir))
    checkpointed = read_checkpoint(last)["global_step"]
    assert 0 < checkpointed < killed_at < steps - 1
    assert not (run_dir / "summary.json").exists()

    resumed = subprocess.run(
        _fit_command([*arguments, "--ckpt_path", "last"]),
        env=_environment(tmp_path),
        capture_output=True,
        text=True,
        timeout=180,
        cwd=tmp_path,
    )
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == [run_dir.name]  # the same directory
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["steps"] == steps
    assert read_checkpoint(last)["global_step"] == steps
    assert steps_of(read_metrics(run_dir)) == list(range(steps))  # continuous: no gaps, no repeats
    assert (run_dir / "config-resume-1.yaml").is_file() and (run_dir / "config.yaml").is_file()
    assert (run_dir / f"metrics-before-resume-{checkpointed}.csv").is_file()
    # carried over from the first process: the value it logged at step 0, before the kill
    before = read_metrics_file(run_dir / f"metrics-before-resume-{checkpointed}.csv")
    untrained = [float(row["untrained_val_loss"]) for row in before if row.get("untrained_val_loss")]
    assert len(untrained) == 1 and summary["untrained_val_loss"] == pytest.approx(untrained[0])


def test_ddp_with_two_cpu_processes(tmp_path: Path) -> None:
    arguments = tiny(
        tmp_path,
        "--trainer.strategy", "ddp",
        "--trainer.devices", "2",
        "--trainer.accelerator", "cpu",
        steps=4,
    )  # fmt: skip
    result = subprocess.run(
        _fit_command(arguments), env=_environment(tmp_path), capture_output=True, text=True, timeout=240, cwd=tmp_path
    )
    assert result.returncode == 0, result.stderr[-3000:]
    runs = sorted((tmp_path / "runs").iterdir())
    assert [p.name for p in runs] == ["fixed_swapping-self_attention-s0"]  # both processes share the run
    summary = json.loads((runs[0] / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["steps"] == 4
    assert steps_of(read_metrics(runs[0])) == list(range(4))
    assert read_checkpoint(runs[0] / "checkpoints" / "last.ckpt")["global_step"] == 4


# ---------------------------------------------------------------------------------------
# Benchmarks (tiny smoke runs; the real numbers come from `lemurs bench`)
# ---------------------------------------------------------------------------------------


def test_train_step_and_rollout_benchmarks_run(tmp_path: Path) -> None:
    from lemurs.bench import main as bench_main

    output = tmp_path / "train-step.json"
    arguments = ["train-step", "--repeats", "1", "--batch", "4", "--lightning", "--in-process", "--json", str(output)]
    assert bench_main(arguments) == 0
    rows = json.loads(output.read_text())["rows"]
    assert [(row["mode"], row["batch"]) for row in rows] == [("eager", 4), ("lightning", 4)]
    assert all(row["ms"] > 0 and row["parameters"] == 2208 and row["window"] == 5 for row in rows)
    output = tmp_path / "rollout.json"
    arguments = ["rollout", "--repeats", "1", "--robots", "4", "8", "--steps", "5", "--in-process", "--json", str(output)]
    assert bench_main(arguments) == 0
    rows = json.loads(output.read_text())["rows"]
    assert [(row["task"], row["robots"]) for row in rows] == [
        ("fixed_swapping", 4), ("fixed_swapping", 8), ("time_varying_swapping", 4), ("time_varying_swapping", 8)
    ]  # fmt: skip
    assert all(row["finite"] and row["us_per_robot_step"] > 0 for row in rows)
    for row in rows[:2]:  # the ring: every robot with itself and its two neighbours, |S_i| = 3
        assert row["members_per_robot"] == 3 and row["members_squared_per_robot"] == 9
        assert row["us_per_member_step"] == pytest.approx(row["us_per_robot_step"] / 3)
