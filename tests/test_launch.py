"""The one launcher (lemurs.studies.sweep.launch): children in their own process group, stopped as a group."""

from __future__ import annotations

import inspect
import os
import signal
import sys
import time
from pathlib import Path

import pytest

from lemurs.studies.sweep import launch, runner
from lemurs.studies.sweep.launch import child_environment, execute_logged, start_in_own_group, terminate_group

# A child that starts a grandchild, prints both pids and sleeps; with "ignore" it ignores SIGTERM.
FAMILY = (
    "import os, signal, subprocess, sys, time\n"
    "if 'ignore' in sys.argv: signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
    "grandchild = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])\n"
    "print(os.getpid(), grandchild.pid, flush=True)\n"
    "time.sleep(60)\n"
)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not yet reaped by its parent) counts as gone
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return True


def _pids(log: Path, timeout: float = 30.0) -> tuple[int, int]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for line in log.read_text().splitlines():
            words = line.split()
            if len(words) == 2 and all(word.isdigit() for word in words):
                return int(words[0]), int(words[1])
        time.sleep(0.05)
    raise AssertionError(f"the child printed nothing: {log.read_text()!r}")


def _wait_gone(pid: int, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not _alive(pid):
            return True
        time.sleep(0.05)
    return False


@pytest.mark.parametrize("ignore_sigterm", [False, True])
def test_terminate_group_stops_the_child_and_what_it_started(tmp_path, ignore_sigterm) -> None:
    log_path = tmp_path / "child.log"
    arguments = ["ignore"] if ignore_sigterm else []
    with open(log_path, "a") as log:
        process = start_in_own_group(["{python}", "-c", FAMILY, *arguments], log, child_environment(1))
        child, grandchild = _pids(log_path)
        assert child == process.pid and os.getpgid(grandchild) == process.pid  # one group, the child's own
        assert os.getpgid(process.pid) != os.getpgid(0)  # not this process's group
        began = time.monotonic()
        terminate_group(process, grace=3.0)
        took = time.monotonic() - began
    assert process.returncode == (-signal.SIGKILL if ignore_sigterm else -signal.SIGTERM)
    assert (took >= 3.0) if ignore_sigterm else (took < 3.0)  # SIGKILL only after the grace period
    assert _wait_gone(grandchild)


def test_child_environment_sets_the_thread_count() -> None:
    env = child_environment(3, {"EXTRA": "x"})
    assert env["OMP_NUM_THREADS"] == env["MKL_NUM_THREADS"] == "3"
    assert env["PYTHONUNBUFFERED"] == "1" and env["EXTRA"] == "x"
    assert env["PATH"] == os.environ["PATH"]


def test_execute_logged_appends_to_the_log_and_returns_the_exit_code(tmp_path) -> None:
    log = tmp_path / "logs" / "run.log"
    code = execute_logged(["{python}", "-c", "print('hello'); raise SystemExit(3)"], str(log), {"A": "1"}, None, "# header\n")
    assert code == 3
    assert log.read_text() == "# header\nhello\n"


def test_execute_logged_stops_the_group_when_interrupted(tmp_path, monkeypatch) -> None:
    """An interrupt while the run goes on (a Ray cancellation) stops the child's group, even
    when a second one arrives while stopping, and is re-raised."""
    log = tmp_path / "run.log"
    real_sleep, real_start = time.sleep, launch.start_in_own_group
    interrupts = {0.2: 1, 0.05: 1}  # one in the polling loop, one while stopping
    started = []

    def sleep(seconds: float) -> None:
        if interrupts.get(seconds):
            interrupts[seconds] -= 1
            raise KeyboardInterrupt
        real_sleep(seconds)

    monkeypatch.setattr(launch.time, "sleep", sleep)
    monkeypatch.setattr(launch, "start_in_own_group", lambda *args: started.append(real_start(*args)) or started[-1])
    with pytest.raises(KeyboardInterrupt):
        execute_logged(["{python}", "-c", "import time; time.sleep(60)"], str(log), {}, None, "# header\n")
    assert started[0].returncode == -signal.SIGTERM
    assert interrupts == {0.2: 0, 0.05: 0}
    assert log.read_text() == "# header\n" + launch.STOPPED_NOTE


def test_the_sweep_launches_through_the_one_launcher() -> None:
    assert runner.LocalLauncher is launch.LocalLauncher and runner.RayLauncher is launch.RayLauncher
    assert "max_retries=0)(execute_logged)" in inspect.getsource(launch.RayLauncher)  # the Ray task body
    root = Path(__file__).resolve().parents[1]
    starters = []
    for folder in ("lemurs", "scripts", "tasks", "backbones"):
        for path in (root / folder).rglob("*.py"):
            text = path.read_text()
            if path.name != "launch.py" and ("killpg" in text or "start_new_session" in text):
                starters.append(str(path.relative_to(root)))
    assert starters == []


def test_local_launcher_stop_all_stops_every_group(tmp_path) -> None:
    launcher = launch.LocalLauncher(jobs=2, grace=2.0)
    logs = [tmp_path / "a.log", tmp_path / "b.log"]
    for name, log in zip("ab", logs):
        launcher.start(name, [sys.executable, "-c", FAMILY], log, f"# {name}\n")
    assert launcher.capacity == 0
    pids = [_pids(log) for log in logs]
    assert sorted(launcher.stop_all()) == ["a", "b"]
    for log, (child, grandchild) in zip(logs, pids):
        assert not _alive(child) and _wait_gone(grandchild)
        assert log.read_text().endswith(launch.STOPPED_NOTE)
    assert launcher.capacity == 2
