"""The closed-loop tuning stage of ``lemurs fit`` (``tuning.steps``): the tuned policy beside the
imitation one, its objective in the run's logs, the scores of both in ``summary.json``, and a
failed or mistyped stage that loses nothing the imitation wrote."""

from __future__ import annotations

import argparse
import json
import re

import pytest
import torch

import test_training
from lemurs.checkpoints import load_policy, read_checkpoint
from lemurs.studies.evaluation_inputs import resolve_checkpoint
from lemurs.training import ConfigError, cli_main, fit
from lemurs.training.finetune import FinetuneError

TUNING = ["--tuning.steps", "3", "--tuning.robots", "[4]", "--tuning.trials", "2", "--tuning.lr", "0.02", "--tuning.compile", "false"]


def test_tuning_stage_writes_the_tuned_policy_beside_the_imitation_one(tmp_path) -> None:
    summary = fit(test_training.tiny(tmp_path, *TUNING, "--model.closed_loop_trials", "2"))
    run_dir = tmp_path / "runs" / "fixed_swapping-self_attention-s0"
    best, tuned = run_dir / "checkpoints" / "best.ckpt", run_dir / "checkpoints" / "tuned.ckpt"
    assert summary["status"] == "completed" and best.is_file() and tuned.is_file()
    imitation, tuned_policy = load_policy(best), load_policy(tuned)
    assert any(not torch.equal(a, b) for a, b in zip(imitation.state_dict().values(), tuned_policy.state_dict().values()))
    record = summary["tuning"]
    assert record["steps"] == 3 and record["rollouts"] == "eager" and record["options"]["robots"] == [4]
    # the imitation policy's score is the closed-loop validation that chose best.ckpt, computed again
    assert record["imitation_final_distance"] == pytest.approx(summary["best_score"], rel=1e-5)
    assert record["tuned_final_distance"] is not None and record["tuned_final_distance"] != record["imitation_final_distance"]
    # the objective of every tuning step follows the training rows of metrics.csv
    rows = test_training.read_metrics(run_dir)
    tune_rows = [row for row in rows if row.get("tune_objective")]
    history = read_checkpoint(tuned)["hyper_parameters"]["finetune_history"]
    assert [int(row["step"]) for row in tune_rows] == [6, 7, 8]
    assert max(int(row["step"]) for row in rows if row.get("train_loss")) < 6
    assert [float(row["tune_objective"]) for row in tune_rows] == pytest.approx([h["objective"] for h in history])
    assert json.loads((run_dir / "summary.json").read_text())["tuning"] == record
    # a run directory names its tuned policy; the imitation one is still there by name
    assert resolve_checkpoint(run_dir) == tuned and resolve_checkpoint(best) == best


def test_tuning_objective_reaches_the_wandb_run(tmp_path) -> None:
    summary = fit(test_training.tiny(tmp_path, *TUNING, "--tuning.steps", "2", "--model.closed_loop_trials", "1", wandb="offline"))
    run_dir = tmp_path / "runs" / "fixed_swapping-self_attention-s0"
    (run_file,) = (run_dir / "wandb").glob("offline-run-*/run-*.wandb")
    logged = []
    for record in test_training.wandb_records(run_file):
        if record.WhichOneof("record_type") == "history":
            items = {"/".join(item.nested_key) or item.key: json.loads(item.value_json) for item in record.history.item}
            if "tune_objective" in items:
                logged.append((items["trainer/global_step"], items["tune_objective"]))
    history = read_checkpoint(run_dir / "checkpoints" / "tuned.ckpt")["hyper_parameters"]["finetune_history"]
    assert summary["status"] == "completed"
    assert [step for step, _ in logged] == [6, 7]
    assert [value for _, value in logged] == pytest.approx([h["objective"] for h in history])


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--tuning.steps", "-1"], "tuning.steps must be 0 (off) or a positive integer, got -1"),
        (["--tuning.steps", "2", "--tuning.robots", "[5]"], "robots 5: task 'fixed_swapping' rejects it"),
        (["--tuning.steps", "2", "--tuning.lr", "0"], "lr must be positive, got 0.0"),
        (["--tuning.steps", "2", "--tuning.robots", "[]"], "robots must name at least one team size"),
        (["--tuning.stepz", "2"], "stepz"),
        (["--model.backbone", "mlp", "--tuning.steps", "2", "--tuning.robots", "[4, 12]"], "robots 12: backbone 'mlp' is a fixed-size encoder"),
    ],
)
def test_bad_tuning_config_fails_before_any_work(tmp_path, extra, message) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)):
        fit(test_training.tiny(tmp_path, *extra))
    assert not list(tmp_path.glob("runs/*"))


def test_failed_tuning_keeps_the_imitation_run(tmp_path, monkeypatch, capsys) -> None:
    def fail(policy, **options):
        raise FinetuneError("the closed-loop objective at n = 4 is nan at step 1: nothing was written")

    monkeypatch.setattr("lemurs.training.tuning_stage.finetune", fail)
    code = cli_main(["fit", *test_training.tiny(tmp_path, *TUNING)])
    assert code == 1
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert error.startswith("lemurs fit: the closed-loop tuning stage failed: the closed-loop objective at n = 4 is nan")
    assert "best.ckpt, metrics and config kept in" in error
    run_dir = tmp_path / "runs" / "fixed_swapping-self_attention-s0"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "failed" and "FinetuneError" in summary["error"] and summary["steps"] == 6
    assert (run_dir / "checkpoints" / "best.ckpt").is_file() and (run_dir / "checkpoints" / "last.ckpt").is_file()
    assert not (run_dir / "checkpoints" / "tuned.ckpt").exists()
    assert resolve_checkpoint(run_dir) == run_dir / "checkpoints" / "best.ckpt"


def test_resuming_a_run_whose_tuning_failed_runs_the_stage(tmp_path, monkeypatch) -> None:
    from lemurs.training import tuning_stage

    real = tuning_stage.finetune
    monkeypatch.setattr(tuning_stage, "finetune", lambda policy, **options: (_ for _ in ()).throw(KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        fit(test_training.tiny(tmp_path, *TUNING, "--model.closed_loop_trials", "2", name="r"))
    run_dir = tmp_path / "runs" / "r"
    assert json.loads((run_dir / "summary.json").read_text())["status"] == "failed"
    rows_before = test_training.read_metrics(run_dir)
    monkeypatch.setattr(tuning_stage, "finetune", real)
    resumed = fit(test_training.tiny(tmp_path, *TUNING, "--model.closed_loop_trials", "2", "--ckpt_path", "last", name="r"))
    assert resumed["status"] == "completed" and resumed["steps"] == 6 and resumed["tuning"]["steps"] == 3
    assert (run_dir / "checkpoints" / "tuned.ckpt").is_file()
    rows = test_training.read_metrics(run_dir)
    # the training rows are kept as they were; the tuning rows follow them
    def training_rows(table):
        return [{key: value for key, value in row.items() if value} for row in table if row.get("train_loss") or row.get("val_loss")]

    assert training_rows(rows) == training_rows(rows_before)
    assert [int(row["step"]) for row in rows if row.get("tune_objective")] == [6, 7, 8]
    # a finished tuned run is left as it is
    again = fit(test_training.tiny(tmp_path, *TUNING, "--model.closed_loop_trials", "2", "--ckpt_path", "last", name="r"))
    assert again == json.loads((run_dir / "summary.json").read_text())


def test_closed_loop_bench_reads_the_tuned_policy_of_a_sweep_run(tmp_path) -> None:
    from lemurs.benchmarks.closed_loop import evaluated_checkpoints

    sweep = tmp_path / "sweep"
    checkpoints = sweep / "runs" / "a" / "checkpoints"
    checkpoints.mkdir(parents=True)
    (checkpoints / "best.ckpt").write_bytes(b"imitation")
    entry = {"name": "a", "run_dir": "runs/a", "status": "completed", "task": "fixed_swapping", "backbone": "self_attention", "seed": 1}
    (sweep / "index.json").write_text(json.dumps({"runs": [entry]}))
    args = argparse.Namespace(sweep=str(sweep), checkpoints=None, imitation_too=True)
    assert [(path.name, variant) for path, variant, *_ in evaluated_checkpoints(args)] == [("best.ckpt", "default")]
    (checkpoints / "tuned.ckpt").write_bytes(b"tuned")
    found = evaluated_checkpoints(args)
    assert [(path.name, variant, seed) for path, variant, _, _, seed in found] == [
        ("tuned.ckpt", "default", 1),
        ("best.ckpt", "default (imitation)", 1),
    ]
