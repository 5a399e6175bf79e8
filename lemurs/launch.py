"""Child processes in their own process group: the one launcher of the sweep.

Every run is a child started in a new session (:func:`start_in_own_group`: Ctrl-C reaches the
parent only, which stops its children itself) with stdout and stderr appended to a log.
Stopping a child signals its whole group (:func:`signal_group`, :func:`terminate_group`:
SIGTERM, then SIGKILL after a grace period), so the processes it started stop with it.
:class:`LocalLauncher` runs a few such children at a time on this machine;
:func:`execute_logged` runs one to completion (the body of a Ray task of
:class:`lemurs.sweep.RayLauncher`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any, Mapping, Sequence

#: The note a stopped run's log ends with.
STOPPED_NOTE = "\n# lemurs sweep: run stopped (sweep interrupted)\n"


def child_environment(threads: int, extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """This process's environment with ``threads`` OpenMP/MKL threads, unbuffered Python and ``extra``."""
    env = dict(os.environ)
    env.update({"OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads), "PYTHONUNBUFFERED": "1"})
    env.update(extra or {})
    return env


def materialise(command: Sequence[str]) -> list[str]:
    """``command`` with the placeholder ``{python}`` replaced by this interpreter."""
    return [sys.executable if part == "{python}" else part for part in command]


def start_in_own_group(
    command: Sequence[str], log: IO[str], env: Mapping[str, str], cwd: str | None = None
) -> subprocess.Popen:
    """Start ``command`` in a new session (its own process group), output appended to ``log``."""
    return subprocess.Popen(
        materialise(command),
        stdout=log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        env=dict(env),
        cwd=cwd,
        start_new_session=True,  # Ctrl-C reaches the parent only; it stops the children itself
    )


def signal_group(process: subprocess.Popen, signum: int) -> None:
    """Send ``signum`` to the process group of a child that is still running."""
    if process.poll() is None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(process.pid, signum)


def terminate_group(process: subprocess.Popen, grace: float, *, finish_when_interrupted: bool = False) -> None:
    """SIGTERM the child's process group, SIGKILL it after ``grace`` seconds; return once it exited.

    ``finish_when_interrupted``: an exception raised meanwhile (a second Ctrl-C, a Ray
    cancellation delivered again) does not stop the stopping; otherwise it propagates.
    """
    if process.poll() is not None:
        return
    signal_group(process, signal.SIGTERM)
    deadline = time.monotonic() + grace
    killed = False
    while process.poll() is None:
        try:
            if not killed and time.monotonic() >= deadline:
                signal_group(process, signal.SIGKILL)
                killed = True
            time.sleep(0.05)
        except BaseException:
            if not finish_when_interrupted:
                raise


def execute_logged(command: Sequence[str], log_path: str, env: Mapping[str, str], cwd: str | None, header: str) -> int:
    """Run ``command`` with stdout and stderr appended to ``log_path``; its exit code.

    This is the body of a Ray task (importable, so workers can run it). Cancelling the task
    (a ``KeyboardInterrupt`` in the worker) stops the child's whole process group.
    """
    environment = dict(os.environ)
    environment.update(env)
    if cwd is not None and not os.path.isdir(cwd):
        cwd = None
    Path(log_path).parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "a", encoding="utf-8") as log:
        log.write(header)
        log.flush()
        process = start_in_own_group(command, log, environment, cwd)
        try:
            # Poll rather than block in waitpid: Ray delivers a cancellation as an exception
            # raised between bytecodes, which a blocking wait would never reach.
            while process.poll() is None:
                time.sleep(0.2)
            return process.returncode
        except BaseException:
            log.write(STOPPED_NOTE)
            log.flush()
            terminate_group(process, 10.0, finish_when_interrupted=True)
            raise


class LocalLauncher:
    """``--jobs`` child processes at a time on this machine."""

    def __init__(self, jobs: int, grace: float = 10.0) -> None:
        self.jobs = max(1, jobs)
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        self.threads = max(1, cores // self.jobs)
        self.grace = grace
        self._running: dict[str, tuple[subprocess.Popen, Any]] = {}

    @property
    def capacity(self) -> int:
        return self.jobs - len(self._running)

    def start(self, name: str, command: list[str], log_path: Path, header: str) -> None:
        log = open(log_path, "a", encoding="utf-8")
        log.write(header)
        log.flush()
        try:
            process = start_in_own_group(command, log, child_environment(self.threads))
        except OSError:
            log.close()
            raise
        self._running[name] = (process, log)

    def poll(self, timeout: float) -> list[tuple[str, int]]:
        deadline = time.monotonic() + timeout
        while True:
            finished = []
            for name, (process, log) in list(self._running.items()):
                code = process.poll()
                if code is not None:
                    log.close()
                    del self._running[name]
                    finished.append((name, code))
            if finished or time.monotonic() >= deadline or not self._running:
                return finished
            time.sleep(0.05)

    def stop_all(self) -> list[str]:
        names = list(self._running)
        for process, log in self._running.values():  # SIGTERM all first, so they stop together
            with contextlib.suppress(Exception):
                log.write(STOPPED_NOTE)
                log.flush()
            signal_group(process, signal.SIGTERM)
        for name in names:
            process, log = self._running.pop(name)
            terminate_group(process, self.grace)
            log.close()
        return names

    def close(self) -> None:
        self.stop_all()


__all__ = [
    "LocalLauncher",
    "child_environment",
    "execute_logged",
    "materialise",
    "signal_group",
    "start_in_own_group",
    "terminate_group",
]
