"""Invalid ``--trainer.*`` numbers: one line naming the option and the valid values, exit 2,
and no run directory (nor run root) created."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from lemurs.training import cli_main
from lemurs.training.errors import ConfigError
from lemurs.training.trainer_options import check_trainer_options

BASE = Path(__file__).resolve().parents[1] / "configs" / "base.yaml"


def arguments(tmp_path: Path, *extra: str) -> list[str]:
    return [
        "fit", "--config", str(BASE), "--run_root", str(tmp_path / "runs"), "--wandb_mode", "disabled",
        "--data.cache_dir", str(tmp_path / "data"), "--data.trajectories", "4", "--data.samples", "20",
        "--data.batch_size", "8", "--data.eval_windows", "12", "--trainer.enable_progress_bar", "false", *extra,
    ]  # fmt: skip


@pytest.mark.parametrize(
    "option, value, valid",
    [
        ("max_steps", "-5", "an integer ≥ 0, or -1 for no limit"),
        ("val_check_interval", "0", "a positive integer (training steps between validations"),
        ("val_check_interval", "0.5", "a positive integer"),
        ("log_every_n_steps", "0", "a positive integer, or null"),
        ("max_epochs", "-2", "an integer ≥ 0, -1 for no limit, or null"),
        ("devices", "0", "a positive integer, -1 for all"),
        ("max_time", "abc", "a duration DD:HH:MM:SS, or null"),
    ],
)
def test_a_bad_trainer_number_is_one_line_exit_2_and_no_run_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], option: str, value: str, valid: str
) -> None:
    assert cli_main(arguments(tmp_path, f"--trainer.{option}", value)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert re.match(rf"lemurs fit: error: --trainer\.{option}: got '?{re.escape(value)}'?; valid: ", err), err
    assert valid in err, err
    assert not (tmp_path / "runs").exists() and not (tmp_path / "data").exists()


def test_valid_trainer_numbers_pass() -> None:
    check_trainer_options(
        {"max_steps": -1, "min_steps": None, "max_epochs": -1, "val_check_interval": 500, "log_every_n_steps": 1,
         "num_sanity_val_steps": -1, "limit_val_batches": 0.5, "gradient_clip_val": 0, "devices": "auto",
         "check_val_every_n_epoch": None, "accumulate_grad_batches": 1, "max_time": "00:00:10:00"}
    )  # fmt: skip
    check_trainer_options({"max_steps": 0, "val_check_interval": "00:00:01:00", "devices": [0]})
    for bad in ({"max_steps": True}, {"limit_val_batches": 1.5}, {"gradient_clip_val": -0.1}, {"num_nodes": 0}):
        with pytest.raises(ConfigError):
            check_trainer_options(bad)


def test_a_trainer_option_lightning_rejects_is_an_error_line_and_leaves_no_run_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli_main(arguments(tmp_path, "--trainer.strategy", "bogus", "--run_name", "run")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("lemurs fit: error: the trainer config is invalid: ") and "strategy='bogus'" in err[-1]
    assert "Traceback" not in "\n".join(err)
    assert not (tmp_path / "runs" / "run").exists()
