"""``lemurs fit`` from a user's side: resuming finished runs, mistyped run names, help, errors."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import json
import re
import warnings
from pathlib import Path

import pytest

from lemurs.training import ConfigError, cli_main, fit

REPOSITORY = Path(__file__).resolve().parents[1]
BASE = REPOSITORY / "configs" / "base.yaml"


def tiny(tmp_path: Path, *extra: str, steps: int = 6, name: str = "run") -> list[str]:
    """``lemurs fit`` arguments for a run of a few steps on a tiny dataset."""
    return [
        "--config", str(BASE), "--run_root", str(tmp_path / "runs"), "--run_name", name,
        "--wandb_mode", "disabled", "--data.cache_dir", str(tmp_path / "data"),
        "--data.trajectories", "4", "--data.samples", "20", "--data.batch_size", "8",
        "--data.eval_windows", "12", "--data.resample_every", "2", "--trainer.max_steps", str(steps),
        "--trainer.val_check_interval", "3", "--checkpoint_every", "2",
        "--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false", *extra,
    ]  # fmt: skip


def val_losses(run_dir: Path) -> list[float]:
    with open(run_dir / "metrics.csv", newline="") as handle:
        return [float(row["val_loss"]) for row in csv.DictReader(handle) if row.get("val_loss")]


def snapshot(run_dir: Path) -> dict[str, bytes]:
    return {str(p.relative_to(run_dir)): p.read_bytes() for p in sorted(run_dir.rglob("*")) if p.is_file()}


def test_resuming_a_finished_run_changes_nothing_and_says_so(tmp_path: Path, capsys) -> None:
    summary = fit(tiny(tmp_path))
    run_dir = tmp_path / "runs" / "run"
    before = snapshot(run_dir)
    assert summary["best_val_loss"] == pytest.approx(min(val_losses(run_dir)))
    capsys.readouterr()
    assert cli_main(["fit", *tiny(tmp_path), "--ckpt_path", "last"]) == 0
    err = capsys.readouterr().err
    assert "already reached max_steps (6 of 6)" in err and "nothing changed" in err
    assert snapshot(run_dir) == before  # summary, metrics, checkpoints and configs as they were
    assert fit([*tiny(tmp_path), "--ckpt_path", "last"]) == json.loads((run_dir / "summary.json").read_text())
    assert snapshot(run_dir) == before


def test_resuming_further_keeps_the_best_loss_the_run_recorded(tmp_path: Path) -> None:
    first = fit(tiny(tmp_path, steps=6))
    resumed = fit([*tiny(tmp_path, steps=9), "--ckpt_path", "last"])
    run_dir = tmp_path / "runs" / "run"
    assert resumed["steps"] == 9 and resumed["final_val_loss"] is not None
    assert resumed["best_val_loss"] <= first["best_val_loss"]
    assert resumed["best_val_loss"] == pytest.approx(min(val_losses(run_dir)))


def test_resuming_a_mistyped_run_name_fails_and_names_the_runs(tmp_path: Path, capsys) -> None:
    (tmp_path / "runs" / "quickstart" / "checkpoints").mkdir(parents=True)
    (tmp_path / "runs" / "flocking-mlp-s0" / "checkpoints").mkdir(parents=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a clear error, not a UserWarning
        code = cli_main(["fit", *tiny(tmp_path, name="quickstrat"), "--ckpt_path", "last"])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "no run 'quickstrat'" in err and "existing runs: flocking-mlp-s0, quickstart" in err
    assert "did you mean 'quickstart'?" in err
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["flocking-mlp-s0", "quickstart"]
    assert not (tmp_path / "data").exists()  # nothing generated


@pytest.mark.parametrize(
    "extra, expected",
    [
        (["--data.robots", "0"], r"^lemurs fit: error: --data\.robots: .*0 does not conform to restriction v>0"),
        (["--data.step", "-1"], r"^lemurs fit: error: --data\.step: got '-1\.0'"),
        (["--model.j_form", "bogus"], r"^lemurs fit: error: --model\.j_form: got 'bogus'.*gyrator"),
        (
            ["--trainer.max_stepz", "3"],
            r"^lemurs fit: error: unknown option --trainer\.max_stepz \(did you mean --trainer\.max_steps\?\); "
            r"valid --trainer\.\* options: .*--trainer\.max_epochs, --trainer\.max_steps,",
        ),
        (["--data.batch_size", "0"], r"^lemurs fit: error: the data config is invalid: batch_size"),
    ],
)
def test_bad_options_give_one_line_naming_the_typed_option(tmp_path: Path, capsys, extra, expected) -> None:
    assert cli_main(["fit", *tiny(tmp_path), *extra]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1, err
    assert re.search(expected, err), err
    assert "model.robots" not in err
    assert not (tmp_path / "runs" / "run").exists()


def test_fit_help_lists_the_projects_options_first_each_with_help(capsys) -> None:
    with pytest.raises(SystemExit) as stop:
        cli_main(["fit", "--help"])
    assert stop.value.code == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    assert lines[0].startswith("usage: lemurs fit [--config")
    option_lines = [(i, m.group(1)) for i, line in enumerate(lines) if (m := re.match(r"^  (--[\w.]+)", line))]
    first_trainer = min(i for i, option in option_lines if option.startswith("--trainer."))
    project = [(i, option) for i, option in option_lines if not option.startswith("--trainer")]
    assert max(i for i, _ in project) < first_trainer  # every project option before Lightning's
    assert {"--run_name", "--ckpt_path", "--model.backbone", "--data.robots", "--data.task"} <= {o for _, o in project}
    assert first_trainer > 100 and "Lightning Trainer options" in text  # Lightning's remain reachable
    ends = [i for i, _ in option_lines] + [len(lines)]
    for (start, option), end in zip(option_lines, ends[1:]):
        if option.startswith("--trainer") or option in {"--model", "--data"}:
            continue
        entry = " ".join(lines[start:end])
        described = re.sub(r"\(type: .*", "", entry.split(None, 2)[-1] if len(entry.split(None, 2)) > 2 else "")
        assert re.search(r"[a-z]{3,} [a-z]{2,}", described), f"{option} has no help: {entry!r}"
    assert "Linked arguments" not in text and "lacks type and help" not in text
    assert "'last' continues --run_name's run" in text and "Lightning Model" not in text


def test_a_random_seed_is_chosen_before_the_run_is_named(tmp_path: Path) -> None:
    summary = fit([*tiny(tmp_path, steps=2), "--seed_everything", "true"])
    assert isinstance(summary["seed"], int) and not isinstance(summary["seed"], bool)


def test_config_errors_raise_from_python(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no run 'missing'"):
        fit([*tiny(tmp_path, name="missing"), "--ckpt_path", "last"])


def test_the_command_prints_only_the_error_line(tmp_path: Path) -> None:
    """No "Seed set to 0" (or any other) line before the error, as a user sees it."""
    command = [sys.executable, "-m", "lemurs.cli", "fit", *tiny(tmp_path), "--data.batch_size", "0"]
    environment = {**os.environ, "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1"}
    result = subprocess.run(command, capture_output=True, text=True, env=environment, timeout=300)
    assert result.returncode == 2
    lines = (result.stdout + result.stderr).strip().splitlines()
    assert lines == ["lemurs fit: error: the data config is invalid: batch_size must be a positive integer, got 0"]


def test_a_yaml_syntax_error_names_the_config_file(tmp_path: Path, capsys) -> None:
    broken = tmp_path / "broken.yaml"
    broken.write_text("trainer:\n  max_steps: [1, 2\n")
    assert cli_main(["fit", "--config", str(BASE), "--config", str(broken), "--run_root", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"'{broken}', line 2" in err and "<unicode string>" not in err, err
    assert not (tmp_path / "runs").exists()
