"""``run_sweep``: plan a sweep, decide what each run needs, launch the runs and keep the index current."""

from __future__ import annotations

import contextlib
import fnmatch
import os
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from lemurs import stopping
from lemurs.files import atomic_write_text
from lemurs.studies.sweep.actions import (
    STARTING_ACTIONS,
    describe_action,
    plan_entries,
    previous_runs,
    print_plan,
    summary_metrics,
)
from lemurs.studies.sweep.errors import SweepError
from lemurs.studies.sweep.export import export_wandb_sweep
from lemurs.studies.sweep.index import failure_reason, load_index, now, read_summary, set_aside, sweep_lock, write_index
from lemurs.studies.sweep.launch import LocalLauncher, RayLauncher, materialise
from lemurs.studies.sweep.plan import check_plans, plan_runs
from lemurs.studies.sweep.spec import SweepSpec, load_spec

DEFAULT_FIT_COMMAND = ("{python}", "-m", "lemurs.cli", "fit")


@dataclass
class SweepResult:
    """What :func:`run_sweep` did: the sweep directory, the index entries, and per-status counts.

    For a dry run ``runs`` holds the plan (with ``action`` and ``command``) and nothing was written.
    """

    sweep_dir: Path
    runs: list[dict[str, Any]]
    dry_run: bool = False
    interrupted: bool = False
    exported: Path | None = None
    stopped_by: int | None = None  # the signal that stopped the sweep (SIGTERM, SIGINT), if one did

    @property
    def counts(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for entry in self.runs:
            counts[entry["status"]] = counts.get(entry["status"], 0) + 1
        return counts

    def by_status(self, status: str) -> list[dict[str, Any]]:
        return [entry for entry in self.runs if entry["status"] == status]


class _Progress:
    """Runs done / running / failed: a tqdm bar on a terminal, else one status line per event."""

    def __init__(self, total: int, name: str, enabled: bool) -> None:
        self.bar = None
        self.enabled = enabled
        self.total = total
        if enabled and total and sys.stderr.isatty():
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, desc=f"sweep {name}", unit="run", file=sys.stderr, dynamic_ncols=True)

    @staticmethod
    def status(counts: Mapping[str, int]) -> str:
        return f"completed {counts.get('completed', 0)}, running {counts.get('running', 0)}, failed {counts.get('failed', 0)}"

    def update(self, done: bool, counts: Mapping[str, int]) -> None:
        if self.bar is None:
            return
        if done:
            self.bar.update(1)
        self.bar.set_postfix_str(self.status(counts), refresh=True)

    def write(self, message: str) -> None:
        if self.bar is not None:
            self.bar.write(message, file=sys.stderr)
        elif self.enabled:
            print(message, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _format_metric(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, (int, float)) and not isinstance(value, bool) else str(value)


def run_sweep(
    spec_path: str | os.PathLike | Mapping[str, Any],
    *,
    sweep_dir: str | os.PathLike | None = None,
    jobs: int | None = None,
    launcher: str = "local",
    ray_address: str | None = None,
    ray_cpus_per_run: float = 1.0,
    dry_run: bool = False,
    rerun_failed: bool = False,
    export_wandb: str | os.PathLike | None = None,
    only: Sequence[str] | str | None = None,
    command: Sequence[str] | None = None,
    progress: bool = True,
    poll_interval: float = 0.5,
    grace: float = 10.0,
) -> SweepResult:
    """Run (or plan, or export) the sweep ``spec_path``; the Python face of ``lemurs sweep``.

    Args:
        spec_path: the spec YAML (or a parsed mapping).
        sweep_dir: default ``sweeps/<name>``.
        jobs: parallel runs (local launcher; default the spec's ``jobs`` or 1). With Ray, the
            most runs in flight at once (default: all, Ray queues them by resources).
        launcher: ``local`` or ``ray``.
        ray_address: an existing cluster's address (default ``$RAY_ADDRESS`` or ``auto``).
        ray_cpus_per_run: CPUs Ray reserves for each run (also its ``OMP_NUM_THREADS``).
        dry_run: list the runs, what would happen to each and their commands; run nothing.
        rerun_failed: rerun runs that failed before (their old directory and log are kept aside).
        export_wandb: write a wandb sweep config to this file instead of running.
        only: shell-style globs on run names; the other runs are left alone.
        command: the program that trains one run (default ``python -m lemurs.cli fit``); the
            run's ``lemurs fit`` arguments are appended. For tests and wrappers.
        progress: show a progress bar and one line per finished run on stderr.
        poll_interval: seconds between checks of running processes.
        grace: seconds a stopped run gets between SIGTERM and SIGKILL.

    Returns:
        A :class:`SweepResult`. Raises :class:`SweepSpecError` for a bad spec or missing
        config files and :class:`SweepError` for an unusable launcher, both before any run starts.
    """
    if launcher not in ("local", "ray"):
        raise SweepError(f"unknown launcher {launcher!r}; valid launchers: local, ray")
    if jobs is not None and jobs < 1:
        raise SweepError(f"--jobs must be at least 1, got {jobs}")
    spec = load_spec(spec_path)
    plans = plan_runs(spec)
    sweep_dir = Path(sweep_dir) if sweep_dir is not None else Path("sweeps") / spec.name
    sweep_dir = sweep_dir.resolve()

    if export_wandb is not None:
        path = export_wandb_sweep(spec, export_wandb, plans=plans, sweep_dir=sweep_dir)
        return SweepResult(sweep_dir=sweep_dir, runs=[], dry_run=True, exported=path)

    patterns = [only] if isinstance(only, str) else list(only or [])
    selected = {plan.name for plan in plans if not patterns or any(fnmatch.fnmatchcase(plan.name, p) for p in patterns)}
    if patterns and not selected:
        examples = ", ".join(plan.name for plan in plans[:4])
        raise SweepError(f"--only {' '.join(patterns)!r} matches none of the {len(plans)} runs (e.g. {examples})")

    fit_command = materialise(command if command is not None else DEFAULT_FIT_COMMAND)
    if dry_run:
        previous = previous_runs(sweep_dir, keep_aside=False)
        entries, actions = plan_entries(plans, sweep_dir, fit_command, selected, rerun_failed, previous)
        if command is None:  # the options of every run it would start, checked as `lemurs fit` will
            check_plans([plan for plan in plans if actions[plan.name] in STARTING_ACTIONS], sweep_dir / "runs", spec_path)
        for entry in entries:
            entry["action"] = actions[entry["name"]]
        print_plan(spec, sweep_dir, entries, launcher, jobs or spec.jobs or 1)
        return SweepResult(sweep_dir=sweep_dir, runs=entries, dry_run=True)

    with sweep_lock(sweep_dir):  # decide what to run only once no other sweep can change it
        previous = previous_runs(sweep_dir, keep_aside=True)
        entries, actions = plan_entries(plans, sweep_dir, fit_command, selected, rerun_failed, previous)
        if command is None:  # refused when no run could start; a few bad runs fail on their own, logged
            starting = [plan for plan in plans if actions[plan.name] in STARTING_ACTIONS]
            check_plans(starting, sweep_dir / "runs", spec_path, only_if_all_fail=True)
        return _execute(
            spec,
            sweep_dir,
            entries,
            actions,
            launcher=launcher,
            jobs=jobs if jobs is not None else (spec.jobs or 1),
            jobs_given=jobs is not None,
            ray_address=ray_address,
            ray_cpus_per_run=ray_cpus_per_run,
            progress=progress,
            poll_interval=poll_interval,
            grace=grace,
        )


def _execute(
    spec: SweepSpec,
    sweep_dir: Path,
    entries: list[dict[str, Any]],
    actions: dict[str, str],
    *,
    launcher: str,
    jobs: int,
    jobs_given: bool,
    ray_address: str | None,
    ray_cpus_per_run: float,
    progress: bool,
    poll_interval: float,
    grace: float,
) -> SweepResult:
    runs_dir = sweep_dir / "runs"
    by_name = {entry["name"]: entry for entry in entries}
    queue = [entry for entry in entries if actions[entry["name"]] in ("run", "resume", "restart", "rerun")]
    engine: LocalLauncher | RayLauncher | None = None
    if queue:  # a launcher that cannot start fails here, before anything runs
        engine = (
            LocalLauncher(jobs, grace=grace)
            if launcher == "local"
            else RayLauncher(ray_address, ray_cpus_per_run, jobs=jobs if jobs_given else None)
        )
    runs_dir.mkdir(parents=True, exist_ok=True)
    _keep_spec(spec, sweep_dir)
    index = {
        "name": spec.name,
        "spec": str(spec.path.resolve()) if spec.path else None,
        "sweep_dir": str(sweep_dir),
        "launcher": launcher,
        "jobs": jobs,
        "created": now(),
        "runs": entries,
    }
    with contextlib.suppress(SweepError):
        if (sweep_dir / "index.json").is_file():
            index["created"] = load_index(sweep_dir).get("created", index["created"])
    write_index(sweep_dir, index)

    display = _Progress(len(queue), spec.name, progress)
    for entry in entries:
        if actions[entry["name"]] == "failed":
            display.write(f"failed earlier: {entry['name']} (log: {entry['log']}); --rerun-failed reruns it")
        if entry.get("note"):
            display.write(f"note: {entry['name']}: {entry['note']}")
    skipped = sum(1 for a in actions.values() if a == "skip")
    if skipped:
        display.write(f"{skipped} run(s) already completed: skipped")

    # SIGTERM stops the sweep like Ctrl-C (children are stopped, the index says which).
    interrupted, stopped_by = False, None  # stopped_by: the signal, when one stopped it
    with stopping.stop_on_signals():
        try:
            waiting = list(queue)
            running: dict[str, float] = {}
            done = 0
            while engine is not None and (waiting or running):
                while waiting and engine.capacity > 0:
                    entry = waiting.pop(0)
                    _start(entry, actions[entry["name"]], engine, runs_dir)
                    running[entry["name"]] = time.monotonic()
                    write_index(sweep_dir, index)
                    display.update(False, _counts(entries))
                for name, code in engine.poll(poll_interval):
                    entry = by_name[name]
                    _finish(entry, code, time.monotonic() - running.pop(name))
                    done += 1
                    write_index(sweep_dir, index)
                    display.update(True, _counts(entries))
                    display.write(f"{_finished_line(done, len(queue), entry)} | {display.status(_counts(entries))}")
        except (KeyboardInterrupt, stopping.RunStopped, SystemError) as caught:
            # a stop raised inside an extension's call (Ray's wait) reaches Python as a SystemError
            stop = caught.__context__ if isinstance(caught, SystemError) else caught
            if isinstance(caught, SystemError) and not isinstance(stop, (KeyboardInterrupt, stopping.RunStopped)):
                raise
            interrupted, stopped_by = True, getattr(stop, "signum", None)
            stopped = engine.stop_all() if engine is not None else []
            for name in stopped:
                by_name[name].update(
                    status="interrupted", finished=now(), error="stopped by an interrupt of the sweep; run the sweep again to resume it"
                )
            display.write(
                f"sweep interrupted: stopped {len(stopped)} run(s) ({', '.join(stopped) or 'none'}); "
                "run the same command again to resume"
            )
        finally:
            if engine is not None:
                engine.close()
            write_index(sweep_dir, index)
            display.close()
    failed = [entry for entry in entries if entry["status"] == "failed"]
    if progress and failed:
        print(f"{len(failed)} failed run(s):", file=sys.stderr)
        for entry in failed:
            reason = (entry.get("error") or "").strip().splitlines()
            print(f"  {entry['name']}: {reason[-1] if reason else 'failed'} (log: {entry['log']})", file=sys.stderr)
    return SweepResult(sweep_dir=sweep_dir, runs=entries, interrupted=interrupted, stopped_by=stopped_by)


def _counts(entries: list[dict[str, Any]]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for entry in entries:
        counts[entry["status"]] = counts.get(entry["status"], 0) + 1
    return counts


def _keep_spec(spec: SweepSpec, sweep_dir: Path) -> None:
    """Keep the spec next to its runs (``spec.yaml``); a different earlier spec is renamed, not lost."""
    text = spec.path.read_text() if spec.path else yaml.safe_dump(spec.raw, sort_keys=False)
    target = sweep_dir / "spec.yaml"
    if target.is_file():
        if target.read_text() == text:
            return
        set_aside(target, "previous")
    atomic_write_text(target, text)


def _start(entry: dict[str, Any], action: str, engine: LocalLauncher | RayLauncher, runs_dir: Path) -> None:
    run_dir, log = Path(entry["run_dir"]), Path(entry["log"])
    if action in ("restart", "rerun"):
        label = "failed" if action == "rerun" else "incomplete"
        attempts = runs_dir.parent / "attempts"
        kept = [str(p) for p in (set_aside(run_dir, label, attempts), set_aside(log, label, attempts)) if p is not None]
        entry["previous_attempts"] = list(entry.get("previous_attempts") or []) + kept
    entry["attempts"] = int(entry.get("attempts") or 0) + 1
    entry.update(status="running", started=now(), finished=None, error=None, returncode=None, duration_s=None, metrics={})
    header = (
        f"# lemurs sweep: attempt {entry['attempts']} ({describe_action(action)}) started {entry['started']}\n"
        f"# {shlex.join(materialise(entry['command']))}\n"
    )
    try:
        engine.start(entry["name"], entry["command"], log, header)
    except OSError as error:
        entry.update(status="failed", error=f"could not start: {error}", finished=now())
        raise SweepError(f"could not start {entry['command'][0]!r}: {error}") from error


def _finish(entry: dict[str, Any], code: int, seconds: float) -> None:
    summary = read_summary(Path(entry["run_dir"]))
    entry["returncode"] = code
    entry["finished"] = now()
    entry["duration_s"] = round(seconds, 3)
    entry["metrics"] = summary_metrics(summary)
    if summary and summary.get("status") == "completed" and code == 0:
        entry["status"], entry["error"] = "completed", None
        return
    entry["status"] = "failed"
    if summary and summary.get("status") == "failed":
        entry["error"] = summary.get("error") or f"lemurs fit failed (exit code {code})"
    elif code != 0:
        reason = failure_reason(Path(entry["log"]))
        entry["error"] = f"exit code {code}" + (f": {reason}" if reason else "")
    else:
        entry["error"] = f"lemurs fit exited 0 but wrote no completed summary.json in {entry['run_dir']}"


def _finished_line(done: int, total: int, entry: dict[str, Any]) -> str:
    if entry["status"] == "completed":
        best = entry["metrics"].get("best_val_loss")
        return f"[{done}/{total}] completed {entry['name']} (best val_loss {_format_metric(best)}, {entry['duration_s']:.0f} s)"


__all__ = ["DEFAULT_FIT_COMMAND", "SweepResult", "run_sweep"]
