"""Child processes in their own process group: the one launcher of the sweep, on this machine
or as Ray tasks.

Every run is a child started in a new session (:func:`start_in_own_group`: Ctrl-C reaches the
parent only, which stops its children itself) with stdout and stderr appended to a log.
Stopping a child signals its whole group (:func:`signal_group`, :func:`terminate_group`:
SIGTERM, then SIGKILL after a grace period), so the processes it started stop with it.
:class:`LocalLauncher` runs a few such children at a time on this machine;
:func:`execute_logged` runs one to completion: the body of a Ray task of :class:`RayLauncher`,
which runs every run on an existing Ray cluster. Both launchers offer ``capacity``,
``start``, ``poll``, ``stop_all`` and ``close`` to the runner.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any, Mapping, Sequence

from lemurs.studies.sweep.errors import SweepError

#: The note a stopped run's log ends with.
STOPPED_NOTE = "\n# lemurs sweep: run stopped (sweep interrupted)\n"
#: Environment variables the Ray launcher forwards to its tasks (local children inherit all).
FORWARDED_ENV_PREFIXES = ("LEMURS_", "WANDB_")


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


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as error:
        raise SweepError(
            "the 'ray' launcher needs Ray, an optional extra: pip install 'lemurs[ray]' "
            f"(or pip install 'ray[default]'); import failed: {error}"
        ) from None
    return ray


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail fast when nothing listens at a ``HOST:PORT`` Ray address (``ray.init`` would retry
    for minutes). ``auto``, ``local`` and addresses without a port are left to Ray."""
    import socket

    target = address.split("://", 1)[-1]
    host, _, port = target.rpartition(":")
    if not host or not port.isdigit():
        return
    hosts = [host.strip("[]")]
    if hosts[0] in ("127.0.0.1", "localhost", "::1"):
        with contextlib.suppress(Exception):  # Ray itself connects to this node's address instead
            from ray._private.services import get_node_ip_address

            hosts.append(get_node_ip_address())
    for candidate in hosts:
        try:
            with socket.create_connection((candidate, int(port)), timeout=timeout):
                return
        except OSError:
            continue
    raise SweepError(
        f"could not connect to the Ray cluster at {address!r}: nothing listens there; start one with "
        "'ray start --head --port PORT' and pass its address with --ray-address HOST:PORT"
    )


class RayLauncher:
    """Every run a Ray task on an existing cluster, ``cpus_per_run`` CPUs each.

    The task runs the same ``lemurs fit`` command on whichever node Ray picks, with its log
    and run directory at the same paths — so the sweep directory and the configs must be on
    a filesystem every node sees (one machine, NFS, ...). The task's environment is its
    worker's plus this process's ``LEMURS_*`` and ``WANDB_*`` variables and
    ``OMP_NUM_THREADS = floor(cpus_per_run)``. Interrupting the sweep cancels the tasks; a
    cancelled task stops its ``lemurs fit`` process group.
    """

    def __init__(self, address: str | None, cpus_per_run: float, jobs: int | None = None) -> None:
        self.ray = _import_ray()
        self.address = address or os.environ.get("RAY_ADDRESS") or "auto"
        if cpus_per_run <= 0:
            raise SweepError(f"--ray-cpus-per-run must be positive, got {cpus_per_run}")
        self.cpus_per_run = cpus_per_run
        self.jobs = jobs
        _check_reachable(self.address)
        try:
            self.ray.init(address=self.address, log_to_driver=False)
        except Exception as error:  # ConnectionError, auth errors, ...
            raise SweepError(
                f"could not connect to the Ray cluster at {self.address!r} ({type(error).__name__}: {error}); "
                "start one with 'ray start --head' and pass its address with --ray-address HOST:PORT"
            ) from None
        threads = max(1, math.floor(cpus_per_run))
        # A task's environment is its worker's, not this process's: forward the variables that
        # configure a run (dataset cache, wandb) along with the thread count.
        forwarded = {k: v for k, v in os.environ.items() if k.startswith(FORWARDED_ENV_PREFIXES)}
        self.env = {**forwarded, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads), "PYTHONUNBUFFERED": "1"}
        self.remote = self.ray.remote(num_cpus=cpus_per_run, max_retries=0)(execute_logged)
        self._running: dict[str, Any] = {}

    @property
    def capacity(self) -> int:
        return (self.jobs - len(self._running)) if self.jobs else 1_000_000

    def start(self, name: str, command: list[str], log_path: Path, header: str) -> None:
        command = list(command)
        if command and command[0] == sys.executable:
            command[0] = "{python}"  # the worker's interpreter
        self._running[name] = self.remote.remote(command, str(log_path), self.env, os.getcwd(), header)

    def poll(self, timeout: float) -> list[tuple[str, int]]:
        if not self._running:
            return []
        references = list(self._running.values())
        ready, _ = self.ray.wait(references, num_returns=len(references), timeout=timeout)
        finished = []
        for name, reference in list(self._running.items()):
            if reference in ready:
                del self._running[name]
                try:
                    code = int(self.ray.get(reference))
                except Exception as error:  # the task itself failed (worker died, ...)
                    code = -1
                    with contextlib.suppress(Exception):
                        print(f"ray task for {name} failed: {error}", file=sys.stderr)
                finished.append((name, code))
        return finished

    def stop_all(self) -> list[str]:
        names = list(self._running)
        for reference in self._running.values():
            with contextlib.suppress(Exception):
                self.ray.cancel(reference)
        if self._running:
            with contextlib.suppress(Exception):
                self.ray.wait(list(self._running.values()), num_returns=len(self._running), timeout=20)
        self._running.clear()
        return names

    def close(self) -> None:
        self.stop_all()
        with contextlib.suppress(Exception):
            self.ray.shutdown()


__all__ = [
    "LocalLauncher",
    "RayLauncher",
    "child_environment",
    "execute_logged",
    "materialise",
    "signal_group",
    "start_in_own_group",
    "terminate_group",
]
