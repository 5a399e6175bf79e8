"""Every shipped config (``configs/**/*.yaml`` except sweeps) parses and trains, tiny-sized.

Each config is stacked the way its header says (``configs/base.yaml`` first, then the file;
``base.yaml`` and ``quickstart.yaml`` alone), shrunk with a tiny override (2 steps, 4
trajectories of 20 samples, batches of 8) and run in-process. The run's resolved
``config.yaml`` must carry every value the file sets, so a key that is silently dropped fails.
The paper-protocol values of the experiment configs are checked on the resolved config.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import pytest
import yaml

from lemurs.backbones import list_backbones
from lemurs.training import cli_main, fit

REPOSITORY = Path(__file__).resolve().parents[1]
CONFIGS = REPOSITORY / "configs"
BASE = CONFIGS / "base.yaml"
STANDALONE = {"base.yaml", "quickstart.yaml"}
TASKS = ("fixed_swapping", "time_varying_swapping", "flocking")
PAPER_BACKBONES = ("self_attention", "mlp", "gnn", "gnnsa")
#: The tiny override: keys it sets are not compared with the config file's values.
TINY = {
    "trainer.max_steps": "2",
    "trainer.limit_val_batches": "1",
    "trainer.enable_progress_bar": "false",
    "trainer.enable_model_summary": "false",
    "data.trajectories": "4",
    "data.samples": "20",
    "data.batch_size": "8",
    "data.eval_windows": "8",
    # a cold compile takes minutes per graph; the compiled fit has its own test (test_compiled.py)
    "model.compile": "false",
    # the closed-loop tuning stage has its own tests (test_tuning_stage.py)
    "tuning.steps": "0",
}


def shipped_configs() -> list[Path]:
    return sorted(p for p in CONFIGS.rglob("*.yaml") if "sweeps" not in p.relative_to(CONFIGS).parts)


def stack(path: Path) -> list[str]:
    return ["--config", str(path)] if path.name in STANDALONE else ["--config", str(BASE), "--config", str(path)]


def leaves(tree: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(tree, dict) and tree:
        found: dict[str, Any] = {}
        for key, value in tree.items():
            found.update(leaves(value, f"{prefix}{key}."))
        return found
    return {prefix[:-1]: tree}


def read_metrics(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "metrics.csv", newline="") as handle:
        return list(csv.DictReader(handle))


def resolved_config(arguments: list[str], capsys: pytest.CaptureFixture) -> dict[str, Any]:
    with pytest.raises(SystemExit) as caught:
        cli_main(["fit", *arguments, "--print_config"])
    assert caught.value.code == 0
    return yaml.safe_load(capsys.readouterr().out)


def test_every_task_and_paper_backbone_has_an_experiment_config() -> None:
    names = {p.stem for p in (CONFIGS / "experiments").glob("*.yaml")}
    assert names >= {f"{task}-{backbone}" for task in TASKS for backbone in PAPER_BACKBONES}
    assert {p.stem for p in (CONFIGS / "tasks").glob("*.yaml")} >= set(TASKS)
    assert (CONFIGS / "quickstart.yaml").is_file()


@pytest.mark.parametrize("path", shipped_configs(), ids=lambda p: str(p.relative_to(CONFIGS)))
def test_config_trains_a_few_steps(path: Path, tmp_path_factory: pytest.TempPathFactory) -> None:
    content = yaml.safe_load(path.read_text()) or {}
    backbone = (content.get("model") or {}).get("backbone")
    if backbone is not None and backbone not in list_backbones():
        pytest.fail(f"{path.name} names backbone {backbone!r}, which is not registered: {list_backbones()}")
    tmp_path = tmp_path_factory.mktemp(path.stem)
    cache = tmp_path_factory.getbasetemp() / "config-datasets"  # shared: one dataset per task
    overrides = [f"--{key}={value}" for key, value in TINY.items()]
    arguments = [
        *stack(path),
        *overrides,
        "--run_root", str(tmp_path / "runs"),
        "--wandb_mode", "disabled",
        "--data.cache_dir", str(cache),
    ]  # fmt: skip
    summary = fit(arguments)
    assert summary["status"] == "completed" and summary["steps"] == 2
    # the summary's losses are the ones the logger wrote to metrics.csv, and are real losses
    rows = read_metrics(Path(summary["run_dir"]))
    untrained = [float(row["untrained_val_loss"]) for row in rows if row.get("untrained_val_loss")]
    validation = [float(row["val_loss"]) for row in rows if row.get("val_loss")]
    assert len(untrained) == 1 and validation, f"{path.name}: metrics.csv lacks the validation losses"
    assert summary["untrained_val_loss"] == pytest.approx(untrained[0]) and untrained[0] > 0
    assert summary["final_val_loss"] == pytest.approx(validation[-1]) and validation[-1] > 0
    run_dir = Path(summary["run_dir"])
    written = leaves(yaml.safe_load((run_dir / "config.yaml").read_text()))
    for key, value in leaves(content).items():
        if key in TINY or key in {"run_root", "run_name", "wandb_mode", "data.cache_dir"}:
            continue
        assert key in written, f"{path.name}: {key} is not part of the resolved config"
        assert written[key] == value, f"{path.name}: {key} = {written[key]!r} in the run, {value!r} in the file"
    stored = json.loads((run_dir / "summary.json").read_text())
    assert (stored["status"], stored["steps"]) == ("completed", 2)
    assert Path(stored["run_dir"]) == run_dir and run_dir.parent == tmp_path / "runs"
    assert stored["final_val_loss"] == pytest.approx(validation[-1])


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("backbone", PAPER_BACKBONES)
def test_experiment_configs_follow_the_paper_protocol(task: str, backbone: str, capsys) -> None:
    config = resolved_config(stack(CONFIGS / "experiments" / f"{task}-{backbone}.yaml"), capsys)
    assert config["model"]["backbone"] == backbone and config["data"]["task"] == task
    assert config["trainer"]["max_steps"] == 10000 and config["model"]["lr"] == 0.001
    assert config["model"]["solver"] == "euler" and config["model"]["hops"] == 1
    data = config["data"]
    assert (data["robots"], data["trajectories"], data["samples"], data["step"]) == (4, 400, 250, 0.04)
    assert (data["window"], data["window_stride"], data["batch_size"], data["resample_every"]) == (5, None, 200, 100)
    assert config["trainer"]["inference_mode"] is False and config["trainer"]["enable_progress_bar"] is True
    # every experiment config (10 000 steps) trains compiled: measured faster end to end (docs/benchmarks.md)
    assert config["model"]["compile"] is True
    # the closed-loop tuning stage is off: it raised the interaction ratio (docs/results.md)
    assert config["tuning"]["steps"] == 0
    # training teams of at most 16 robots, the paper's largest training size
    assert max([data["robots"], *(data["mixed_robots"] or [])]) <= 16


def test_sweeps_over_the_experiment_configs_compare_imitation() -> None:
    """The paper's studies (comparison, scalability, ablations) run the experiment configs and
    compare window losses and training sizes: they leave the tuning stage out."""
    specs = [yaml.safe_load(path.read_text()) for path in sorted((CONFIGS / "sweeps").glob("*.yaml"))]
    over_experiments = [spec for spec in specs if "run_config" in spec]
    assert over_experiments
    for spec in over_experiments:
        assert spec["overrides"]["tuning.steps"] == 0, spec["name"]


def test_base_config_is_the_paper_protocol_and_checkpoints_periodically(capsys) -> None:
    config = resolved_config(["--config", str(BASE)], capsys)
    assert config["trainer"]["max_steps"] == 10000 and config["model"]["lr"] == 0.001
    assert config["data"]["batch_size"] == 200 and config["data"]["resample_every"] == 100
    assert config["data"]["window"] == 5 and config["model"]["solver"] == "euler"
    assert config["checkpoint_every"] > 0 and config["trainer"]["log_every_n_steps"] == 1
    assert config["trainer"]["check_val_every_n_epoch"] is None


def test_quickstart_is_self_attention_on_fixed_swapping_with_four_robots(capsys) -> None:
    config = resolved_config(["--config", str(CONFIGS / "quickstart.yaml")], capsys)
    assert config["model"]["backbone"] == "self_attention"
    assert config["data"]["task"] == "fixed_swapping" and config["data"]["robots"] == 4
    assert config["trainer"]["max_steps"] <= 3000  # CPU-sized
    assert config["tuning"]["steps"] == 0  # no closed-loop tuning stage
    assert max([4, *config["data"]["mixed_robots"]]) <= 16  # teams of at most 16 robots in training


@pytest.mark.slow
def test_quickstart_follows_the_expert_in_closed_loop(tmp_path: Path) -> None:
    """The real quickstart (minutes on 2 CPU cores): run with ``pytest -m slow``.

    Its best checkpoint is chosen by how closely the executed 10 s closed loop follows the
    expert at n = 4 and 12 (``val_tracking_loss``). Evaluated on other starts it follows the
    expert better than robots that ignore each other (interaction ratio measured 0.46–0.51 /
    0.56–0.60 at n = 4 / 12 over seeds 0–2), ends near the goals and has no more close pairs
    than the expert.
    """
    summary = fit(["--config", str(CONFIGS / "quickstart.yaml"), "--run_root", str(tmp_path), "--wandb_mode", "disabled"])
    assert summary["status"] == "completed" and summary["best_by"] == "val_tracking_loss"
    assert summary["best_score"] <= 0.8
    assert summary["best_val_loss"] <= summary["untrained_val_loss"] / 3
    from lemurs.studies.evaluate import evaluate

    run_dir = Path(summary["run_dir"])
    assert not (run_dir / "checkpoints" / "tuned.ckpt").exists()  # no tuning stage
    report = evaluate(run_dir / "checkpoints" / "best.ckpt", robots=[4, 12], trials=10, write=False, progress=False)
    for record in report["team_sizes"]:
        assert record["interaction_ratio"] <= 0.7, record["robots"]
        assert record["metrics"]["final_distance_learned"]["mean"] <= 0.2, record["robots"]
        assert record["close_pairs"] <= record["expert_close_pairs"], record["robots"]
