"""SIGTERM and Ctrl-C stop a command within seconds and keep what it saved (lemurs.stopping),
and the torch thread count is chosen from the team sizes (lemurs.threads). Real subprocesses."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from lemurs.threads import MANY_ROBOTS, MAX_THREADS_ENVIRONMENT, choose_threads, threads_for

REPOSITORY = Path(__file__).resolve().parents[1]
BASE = REPOSITORY / "configs" / "base.yaml"


def fit_command(tmp_path: Path, *extra: str) -> list[str]:
    return [
        sys.executable, "-m", "lemurs.cli", "fit", "--config", str(BASE), "--run_root", str(tmp_path / "runs"),
        "--run_name", "run", "--wandb_mode", "disabled", "--data.cache_dir", str(tmp_path / "data"),
        "--data.trajectories", "4", "--data.samples", "20", "--data.batch_size", "8", "--data.eval_windows", "12",
        "--trainer.val_check_interval", "5", "--checkpoint_every", "2", "--trainer.enable_progress_bar", "false", *extra,
    ]  # fmt: skip


def environment() -> dict[str, str]:
    return {**os.environ, "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1"}


def wait_for(path: Path, process: subprocess.Popen, seconds: float = 240.0) -> None:
    deadline = time.monotonic() + seconds
    while not path.exists():
        if process.poll() is not None:
            raise AssertionError(f"the process ended ({process.returncode}) before {path} appeared: {process.communicate()}")
        if time.monotonic() > deadline:
            process.kill()
            raise AssertionError(f"{path} did not appear within {seconds} s")
        time.sleep(0.2)


def test_fit_stops_within_seconds_keeps_last_ckpt_and_resumes(tmp_path: Path) -> None:
    """SIGTERM (what timeout, a scheduler or a container stop send; Ctrl-C takes the same path)."""
    signum = signal.SIGTERM
    process = subprocess.Popen(
        fit_command(tmp_path, "--trainer.max_steps", "100000"), env=environment(), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    run = tmp_path / "runs" / "run"
    wait_for(run / "checkpoints" / "last.ckpt", process)
    sent = time.monotonic()
    process.send_signal(signum)
    _, err = process.communicate(timeout=60)
    assert time.monotonic() - sent < 30, "the run did not stop within 30 s"
    assert process.returncode == 128 + signum, err
    name = signal.Signals(signum).name
    assert f"stopped by {name}" in err and "--ckpt_path last" in err, err
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] != "completed" and name in (summary.get("error") or ""), summary
    assert (run / "metrics.csv").is_file()
    saved = json.loads(
        subprocess.run(
            [sys.executable, "-c", "import json, sys, torch; print(json.dumps(torch.load(sys.argv[1], weights_only=False)['global_step']))",
             str(run / "checkpoints" / "last.ckpt")], capture_output=True, text=True, check=True,
        ).stdout
    )  # fmt: skip
    resumed = subprocess.run(
        fit_command(tmp_path, "--trainer.max_steps", str(saved + 2), "--ckpt_path", "last"), env=environment(),
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr
    assert json.loads((run / "summary.json").read_text())["status"] == "completed"


def test_threads_follow_the_team_sizes(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.delenv(MAX_THREADS_ENVIRONMENT, raising=False)
    assert threads_for([4, 12, 128]) == 1
    assert threads_for([4, MANY_ROBOTS], cores=2) == 2
    assert choose_threads(None, [4, 64]) == (1, "teams of ≤ 64 robots")
    assert choose_threads(3, [4]) == (3, "--threads")
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    assert choose_threads(None, [4]) == (2, "OMP_NUM_THREADS=2")
    monkeypatch.setenv(MAX_THREADS_ENVIRONMENT, "1")  # inside a sweep run: its share of the cores
    assert choose_threads(None, [MANY_ROBOTS]) == (1, f"teams of ≤ {MANY_ROBOTS} robots; at most 1 in this sweep run")
    with pytest.raises(ValueError, match="--threads must be at least 1"):
        choose_threads(0, [4])


def test_evaluate_says_which_threads_it_uses(tmp_path: Path) -> None:
    checkpoint = REPOSITORY / "examples" / "pretrained" / "fixed_swapping-self_attention.ckpt"
    env = {key: value for key, value in environment().items() if key != "OMP_NUM_THREADS"}
    result = subprocess.run(
        [sys.executable, "-m", "lemurs.cli", "evaluate", str(checkpoint), "--robots", "4", "--trials", "1",
         "--horizon", "0.2", "--out", str(tmp_path / "eval"), "--no-progress"],
        env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "lemurs evaluate: using 1 torch thread (teams of ≤ 4 robots); --threads to change" in result.stderr
