"""What one invocation of a sweep does with each run: skip it (completed), leave it (failed),
rerun, resume, restart or run it, or exclude it (``--only``); and the index entries that say so."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import Any, Mapping

from lemurs.studies.sweep.errors import SweepError
from lemurs.studies.sweep.index import METRIC_KEYS, load_index, read_summary, set_aside
from lemurs.studies.sweep.launch import materialise
from lemurs.studies.sweep.plan import RunPlan
from lemurs.studies.sweep.spec import SweepSpec

#: What :func:`decide` says for a run that this invocation starts.
STARTING_ACTIONS = ("run", "resume", "restart", "rerun")


def new_entry(plan: RunPlan, runs_dir: Path, command: list[str]) -> dict[str, Any]:
    return {
        "name": plan.name,
        "task": plan.task,
        "backbone": plan.backbone,
        "seed": plan.seed,
        "overrides": plan.axes,
        "options": plan.options,
        "configs": plan.configs,
        "command": command,
        "status": "pending",
        "run_dir": str(runs_dir / plan.name),
        "log": str(runs_dir / f"{plan.name}.log"),
        "metrics": {},
        "error": None,
        "returncode": None,
        "attempts": 0,
        "previous_attempts": [],
        "started": None,
        "finished": None,
        "duration_s": None,
    }


def summary_metrics(summary: Mapping[str, Any] | None) -> dict[str, Any]:
    """The numbers of a run's ``summary.json`` its index entry keeps (:data:`METRIC_KEYS`)."""
    if not summary:
        return {}
    metrics = {key: summary.get(key) for key in METRIC_KEYS if key in summary}
    tuned = (summary.get("tuning") or {}).get("tuned_final_distance")
    if tuned is not None:
        metrics["tuned_final_distance"] = tuned
    return metrics


def decide(entry: dict[str, Any], previous: Mapping[str, Any] | None, rerun_failed: bool) -> str:
    """What to do with a run: ``skip`` (completed), ``failed`` (leave it), ``rerun`` (a failed
    run, with ``--rerun-failed``), ``resume`` (from its last checkpoint), ``restart`` (an
    incomplete attempt without checkpoint) or ``run``."""
    run_dir = Path(entry["run_dir"])
    summary = read_summary(run_dir)
    previous_status = (previous or {}).get("status")
    if summary and summary.get("status") == "completed":
        return "skip"
    interrupted = previous_status in {"interrupted", "running"}
    failed = (summary and summary.get("status") == "failed" and not interrupted) or (
        previous_status == "failed" and not interrupted
    )
    if failed:
        return "rerun" if rerun_failed else "failed"
    if run_dir.exists():
        if (run_dir / "checkpoints" / "last.ckpt").is_file():
            return "resume"
        return "restart"
    return "run"


def describe_action(action: str) -> str:
    return {
        "skip": "skip (completed)",
        "failed": "leave (failed; --rerun-failed reruns it)",
        "run": "run",
        "resume": "resume from checkpoints/last.ckpt",
        "rerun": "rerun (the failed attempt is kept in attempts/NAME.failed-K)",
        "restart": "restart (the incomplete attempt is kept in attempts/NAME.incomplete-K)",
        "exclude": "exclude (--only)",
    }[action]


def previous_runs(sweep_dir: Path, keep_aside: bool) -> list[dict[str, Any]]:
    """The run entries of an earlier invocation's index; an unreadable index is reported and,
    with ``keep_aside``, renamed ``index.unreadable-K.json`` (not overwritten)."""
    if not (sweep_dir / "index.json").is_file():
        return []
    try:
        runs = load_index(sweep_dir)["runs"]
        return [entry for entry in runs if isinstance(entry, dict) and "name" in entry]
    except SweepError as error:
        kept = set_aside(sweep_dir / "index.json", "unreadable") if keep_aside else None
        print(f"warning: {error}" + (f"; kept as {kept}" if kept else "") + "; statuses come from the runs' summary.json", file=sys.stderr)
        return []


def plan_entries(
    plans: list[RunPlan],
    sweep_dir: Path,
    fit_command: list[str],
    selected: set[str],
    rerun_failed: bool,
    previous_runs: list[dict[str, Any]],
) -> tuple[list[dict[str, Any]], dict[str, str]]:
    """The index entries of a sweep (earlier attempts merged in) and what to do with each run."""
    runs_dir = sweep_dir / "runs"
    previous_index = {entry["name"]: entry for entry in previous_runs}
    entries: list[dict[str, Any]] = []
    actions: dict[str, str] = {}
    for plan in plans:
        previous = previous_index.get(plan.name)
        entry = new_entry(plan, runs_dir, fit_command + plan.arguments(runs_dir))
        if previous:
            for key in ("attempts", "previous_attempts", "started", "finished", "duration_s", "returncode", "error", "metrics"):
                entry[key] = previous.get(key, entry[key])
            # 'running' in an index nobody holds the lock of: that sweep was killed
            entry["status"] = "interrupted" if previous.get("status") == "running" else previous.get("status", "pending")
        action = decide(entry, previous, rerun_failed)
        if plan.name not in selected and action != "skip":
            action = "exclude"
        actions[plan.name] = action
        summary = read_summary(Path(entry["run_dir"]))
        if action == "skip":
            entry.update(status="completed", metrics=summary_metrics(summary), error=None)
            if previous and (previous.get("options"), previous.get("configs")) != (plan.options, plan.configs):
                entry["note"] = "completed earlier with other options or configs; use a new --sweep-dir to run the changed spec"
        elif action == "failed":
            entry["status"] = "failed"
            if summary:
                entry["metrics"] = summary_metrics(summary)
                entry["error"] = summary.get("error") or entry["error"]
        elif action == "exclude":
            if entry["status"] not in ("failed", "interrupted"):
                entry["status"] = "skipped"
        else:
            entry["status"] = "pending"
            if action == "resume":
                entry["command"] = fit_command + plan.arguments(runs_dir, resume=True)
        entries.append(entry)
    return entries, actions


def print_plan(spec: SweepSpec, sweep_dir: Path, entries: list[dict[str, Any]], launcher: str, jobs: int) -> None:
    counts: dict[str, int] = {}
    for entry in entries:
        counts[entry["action"]] = counts.get(entry["action"], 0) + 1
    print(f"sweep {spec.name}: {len(entries)} runs -> {sweep_dir}")
    print(f"launcher {launcher}, jobs {jobs}; " + ", ".join(f"{describe_action(a)}: {n}" for a, n in counts.items()))
    for number, entry in enumerate(entries, 1):
        print(f"[{number}/{len(entries)}] {entry['name']}: {describe_action(entry['action'])}")
        print("    " + shlex.join(materialise(entry["command"])))


__all__ = ["STARTING_ACTIONS", "decide", "describe_action", "new_entry", "plan_entries", "previous_runs", "print_plan", "summary_metrics"]
