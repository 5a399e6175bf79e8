"""The scalability study (paper Fig. 3, right; method §4): every run of a sweep evaluated on
n ∈ {4, 8, 16, 32, 64}, test loss / n as mean ± std over seeds, per training team size.

``lemurs evaluate --scalability SWEEP_DIR`` (or :func:`scalability`) reads the sweep index
``SWEEP_DIR/index.json`` (written by ``lemurs sweep``; a folder ``SWEEP_DIR/runs/*/`` of run
directories without an index works too), evaluates each run's ``checkpoints/best.ckpt``
(``--checkpoint-name`` picks another) with :func:`lemurs.studies.evaluate.evaluate` into
``<run_dir>/evaluation/`` — reusing an ``evaluation.json`` there that was made with the same
checkpoint and settings, unless ``force`` — and aggregates:

* per run and team size: the mean over trials of the test loss / n (and the other metrics);
* per (task, backbone, training n, evaluation n): mean ± std over the runs (the seeds).

The training team size, task and backbone come from each checkpoint itself, so the study
works whatever the sweep's run names. Runs without the checkpoint (failed, pending) and team
sizes a run cannot be evaluated at are listed with the reason.

Outputs in ``SWEEP_DIR/scalability/`` (or ``out``): ``scalability.json`` (settings, per-run
results, aggregated rows, what is missing), ``scalability.csv`` (the aggregated rows),
``scalability.md`` (one table per task: training n × evaluation n) and ``scalability.png``
(one panel per task, one line per training n).

The sweeps of the paper's study are ``configs/sweeps/scalability.yaml`` (paper protocol) and
``configs/sweeps/scalability_cpu.yaml`` (a shortened protocol for a small CPU machine)::

    lemurs sweep configs/sweeps/scalability_cpu.yaml
    lemurs evaluate --scalability sweeps/scalability_cpu
    lemurs evaluate --scalability sweeps/scalability_cpu --only '*-s0-*'   # one seed's runs
"""

from __future__ import annotations

import csv
import fnmatch
import io
import json
import os
import time
from pathlib import Path
from typing import Any, Sequence

from lemurs.checkpoints import load_policy
from lemurs.files import atomic_write_text
from lemurs.studies.evaluate import REPORT_JSON, evaluate, steps_for_horizon
from lemurs.studies.evaluation_inputs import EvaluationError
from lemurs.studies.evaluation_report import jsonable
from lemurs.studies.metric_table import aggregated_metrics
from lemurs.studies.metrics import DEFAULT_COLLISION_DISTANCE, DEFAULT_GOAL_TOLERANCE, summarise
from lemurs.studies.tables import format_table

OUTPUT_DIR = "scalability"

#: The test team sizes of the paper's scalability study (Fig. 3, right).
SCALABILITY_ROBOTS = (4, 8, 16, 32, 64)


def _sweep_entries(sweep_dir: Path) -> list[dict[str, Any]]:
    """The runs of a sweep: index entries, or one entry per ``runs/*/`` folder without an index."""
    if (sweep_dir / "index.json").is_file():
        from lemurs.studies.sweep.index import load_index

        try:
            return [dict(entry) for entry in load_index(sweep_dir)["runs"]]
        except Exception as error:  # a SweepError or a malformed entry
            raise EvaluationError(str(error)) from None
    runs = sweep_dir / "runs"
    if runs.is_dir():
        folders = sorted(path for path in runs.iterdir() if path.is_dir())
        if folders:
            return [{"name": path.name, "run_dir": str(path)} for path in folders]
    raise EvaluationError(
        f"{str(sweep_dir)!r} is not a sweep directory (no index.json and no runs/*/ folders); "
        "run 'lemurs sweep SPEC.yaml' first"
    )


def _run_directory(entry: dict[str, Any], sweep_dir: Path) -> Path:
    """The run's folder: the index's ``run_dir`` as given, relative to the sweep, or ``runs/NAME``."""
    name = str(entry.get("name", ""))
    candidates = []
    if entry.get("run_dir"):
        given = Path(entry["run_dir"])
        candidates += [given, sweep_dir / given] if not given.is_absolute() else [given]
    if name:
        candidates.append(sweep_dir / "runs" / name)
    for candidate in candidates:
        if candidate.is_dir():
            return candidate
    return candidates[0] if candidates else sweep_dir / "runs" / name


def _settings_match(report: dict[str, Any], checkpoint: Path, settings: dict[str, Any]) -> bool:
    stored = report.get("settings", {})
    if os.path.abspath(str(report.get("checkpoint") or "")) != os.path.abspath(str(checkpoint)):
        return False
    return all(stored.get(key) == value for key, value in settings.items())


def _reusable(folder: Path, checkpoint: Path, settings: dict[str, Any]) -> dict[str, Any] | None:
    """A previous evaluation in ``folder`` of this checkpoint (not modified since) with these settings."""
    path = folder / REPORT_JSON
    try:
        if path.stat().st_mtime < checkpoint.stat().st_mtime:
            return None
        report = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return report if isinstance(report, dict) and _settings_match(report, checkpoint, settings) else None


def _run_result(entry: dict[str, Any], report: dict[str, Any], run_dir: Path) -> dict[str, Any]:
    """One run's numbers per team size: the trial means of the aggregated metrics
    (:func:`lemurs.studies.metric_table.aggregated_metrics`)."""
    metadata = report.get("checkpoint_metadata") or {}
    seed = entry.get("seed", metadata.get("seed", metadata.get("seed_everything")))
    sizes = {}
    for record in report["team_sizes"]:
        if record["status"] != "evaluated":
            continue
        metrics = record["metrics"]
        values = {name: metrics.get(name, {}).get("mean") for name in aggregated_metrics()}
        values["diverged_trials"] = round((metrics.get("diverged", {}).get("mean") or 0.0) * metrics.get("diverged", {}).get("total", 0))
        values["trials"] = metrics.get("diverged", {}).get("total")
        sizes[str(record["robots"])] = values
    return {
        "name": entry.get("name", run_dir.name),
        "run_dir": str(run_dir),
        "task": report["task"],
        "backbone": report["backbone"],
        "train_robots": report["trained_robots"],
        "seed": seed,
        "checkpoint": report["checkpoint"],
        "evaluation": str(Path(report["out"]) / REPORT_JSON) if report.get("out") else None,
        "team_sizes": sizes,
        "missing": report.get("missing", {}),
    }


def aggregate(runs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean ± std over runs (seeds) per (task, backbone, training n, evaluation n).

    Each row: ``task, backbone, train_robots, robots, runs, seeds, diverged_trials`` and
    ``{metric}_mean`` / ``{metric}_std`` for each aggregated metric of
    :data:`lemurs.studies.metric_table.METRIC_TABLE` (std over runs, sample
    standard deviation; 0 for one run; runs whose trials all diverged are left out and
    counted in ``diverged_trials``).
    """
    groups: dict[tuple, list[tuple[Any, dict[str, Any]]]] = {}
    for run in runs:
        for size, values in run["team_sizes"].items():
            key = (run["task"], run["backbone"], int(run["train_robots"]), int(size))
            groups.setdefault(key, []).append((run.get("seed"), values))
    rows = []
    for (task, backbone, train, size), members in sorted(groups.items()):
        row: dict[str, Any] = {
            "task": task,
            "backbone": backbone,
            "train_robots": train,
            "robots": size,
            "runs": len(members),
            "seeds": " ".join(str(seed) for seed, _ in members),
            "diverged_trials": sum(values.get("diverged_trials") or 0 for _, values in members),
        }
        for metric in aggregated_metrics():
            summary = summarise([values.get(metric) if values.get(metric) is not None else float("nan") for _, values in members])
            row[f"{metric}_mean"] = summary["mean"]
            row[f"{metric}_std"] = summary["std"]
        rows.append(row)
    return rows


def scalability(
    sweep_dir: str | os.PathLike,
    robots: Sequence[int] = SCALABILITY_ROBOTS,
    trials: int = 10,
    horizon: float | None = None,
    seed: int = 0,
    *,
    checkpoint_name: str = "best",
    out: str | os.PathLike | None = None,
    collision_distance: float = DEFAULT_COLLISION_DISTANCE,
    goal_tolerance: float = DEFAULT_GOAL_TOLERANCE,
    goal_reference: str = "auto",
    force: bool = False,
    progress: bool = True,
    only: str | None = None,
) -> dict[str, Any]:
    """Evaluate every run of a sweep over ``robots`` and aggregate over seeds (module docstring).

    ``only`` (a glob, as ``lemurs sweep --only``) keeps the runs whose name matches: one variant
    of a sweep, or the seeds that were run; the others are left out, not listed as missing.

    Returns the contents of ``scalability.json``: ``settings``, ``runs`` (per-run results),
    ``rows`` (aggregated), ``missing`` (run name → why it has no result), ``out`` and ``files``.
    """
    began = time.perf_counter()
    sweep_dir = Path(sweep_dir)
    if not sweep_dir.is_dir():
        raise EvaluationError(f"sweep directory {str(sweep_dir)!r} does not exist")
    if not checkpoint_name or "/" in checkpoint_name or checkpoint_name.startswith("."):
        raise EvaluationError(f"checkpoint name must be a file name in checkpoints/ such as best or last, got {checkpoint_name!r}")
    file_name = checkpoint_name if checkpoint_name.endswith(".ckpt") else f"{checkpoint_name}.ckpt"
    folder_name = "evaluation" if file_name == "best.ckpt" else f"evaluation-{Path(file_name).stem}"
    entries = _sweep_entries(sweep_dir)
    if only is not None:
        entries = [entry for entry in entries if fnmatch.fnmatchcase(str(entry.get("name") or ""), only)]
        if not entries:
            raise EvaluationError(f"no run of {str(sweep_dir)!r} matches --only {only!r}")
    out_dir = Path(out) if out is not None else sweep_dir / OUTPUT_DIR
    if out_dir.exists() and not out_dir.is_dir():
        raise EvaluationError(f"output folder {str(out_dir)!r} exists and is not a folder; pass another --out")

    from tqdm.auto import tqdm

    runs, missing, reused = [], {}, []
    bar = tqdm(entries, desc="scalability", unit="run", disable=not progress, leave=False)
    try:
        for entry in bar:
            name = str(entry.get("name") or "?")
            bar.set_postfix_str(name)
            run_dir = _run_directory(entry, sweep_dir)
            checkpoint = run_dir / "checkpoints" / file_name
            if not checkpoint.is_file():
                status = entry.get("status")
                missing[name] = f"no checkpoint {str(checkpoint)!r}" + (f" (run status: {status})" if status else "")
                continue
            evaluation_dir = run_dir / folder_name
            report = None
            if not force:
                try:
                    steps = steps_for_horizon(load_policy(checkpoint).task, horizon)
                except (ValueError, OSError):
                    steps = None  # evaluate() below reports what is wrong with the checkpoint
                if steps is not None:
                    settings = {
                        "trials": trials,
                        "steps": steps,
                        "seed": seed,
                        "collision_distance_m": float(collision_distance),
                        "goal_tolerance_m": float(goal_tolerance),
                        "goal_reference": goal_reference,
                    }
                    report = _reusable(evaluation_dir, checkpoint, settings)
                    if report is not None and not set(robots) <= {r["robots"] for r in report["team_sizes"]}:
                        report = None
                    if report is not None:
                        reused.append(name)
            if report is None:
                try:
                    report = evaluate(
                        checkpoint,
                        robots=robots,
                        trials=trials,
                        horizon=horizon,
                        seed=seed,
                        out=evaluation_dir,
                        collision_distance=collision_distance,
                        goal_tolerance=goal_tolerance,
                        goal_reference=goal_reference,
                        progress=False,
                        overwrite=True,  # a stale or --force evaluation of this sweep run is redone in place
                    )
                except (EvaluationError, ValueError, OSError) as error:
                    missing[name] = f"evaluation failed: {' '.join(str(error).split())}"
                    continue
            result = _run_result(entry, report, run_dir)
            result["team_sizes"] = {k: v for k, v in result["team_sizes"].items() if int(k) in set(robots)}
            runs.append(result)
    finally:
        bar.close()

    rows = aggregate(runs)
    skipped_sizes = {
        run["name"]: {n: reason for n, reason in run["missing"].items() if int(n) in set(robots)}
        for run in runs
        if any(int(n) in set(robots) for n in run["missing"])
    }
    result: dict[str, Any] = {
        "sweep_dir": str(sweep_dir),
        "settings": {
            "robots": list(robots),
            "trials": trials,
            "horizon_s": horizon,
            "seed": seed,
            "checkpoint": file_name,
            "collision_distance_m": float(collision_distance),
            "goal_tolerance_m": float(goal_tolerance),
            "goal_reference": goal_reference,
            "only": only,
        },
        "runs": runs,
        "rows": rows,
        "missing": missing,
        "skipped_team_sizes": skipped_sizes,
        "reused_evaluations": reused,
        "out": str(out_dir),
        "files": {},
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {"json": "scalability.json", "csv": "scalability.csv", "markdown": "scalability.md"}
    if rows:
        from lemurs.studies.figures import plot_scalability

        plot_scalability(rows, out_dir / "scalability.png", title=f"Scalability: {sweep_dir.name} (mean ± std over seeds)")
        files["plot"] = "scalability.png"
    result["files"] = files
    result["wall_time_s"] = round(time.perf_counter() - began, 3)
    atomic_write_text(out_dir / "scalability.csv", format_csv(rows))
    atomic_write_text(out_dir / "scalability.md", format_markdown(result))
    atomic_write_text(out_dir / "scalability.json", json.dumps(jsonable(result), indent=2) + "\n")
    return jsonable(result)


def format_csv(rows: Sequence[dict[str, Any]]) -> str:
    """The aggregated rows as CSV (one line per task, backbone, training n and evaluation n)."""
    columns = ["task", "backbone", "train_robots", "robots", "runs", "seeds", "diverged_trials"]
    for metric in aggregated_metrics():
        columns += [f"{metric}_mean", f"{metric}_std"]
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({key: ("" if row.get(key) is None else row.get(key)) for key in columns})
    return buffer.getvalue()


#: The tables of the report, in order: (metric, title).
REPORT_TABLES = (("interaction_ratio", "interaction ratio"), ("loss_per_robot", "test loss / n"))


def _size_table(chosen: Sequence[dict[str, Any]], metric: str) -> list[dict[str, str]]:
    """Rows: training n; columns: evaluation n; cells ``mean ± std (runs)`` of ``metric``."""
    sizes = sorted({row["robots"] for row in chosen})
    table = []
    for train in sorted({row["train_robots"] for row in chosen}):
        line = {"trained with n": str(train)}
        for size in sizes:
            match = [row for row in chosen if row["train_robots"] == train and row["robots"] == size]
            cell = "–"
            if match and match[0].get(f"{metric}_mean") is not None:
                row = match[0]
                cell = f"{row[f'{metric}_mean']:.3g} ± {row[f'{metric}_std']:.2g} ({row['runs']})"
                if row["diverged_trials"]:
                    cell += f", {row['diverged_trials']} diverged"
            line[f"n = {size}"] = cell
        table.append(line)
    return table


def format_markdown(result: dict[str, Any]) -> str:
    """The interaction ratio and the test loss / n, mean ± std over seeds: per task and backbone
    one table of each (rows: training n; columns: evaluation n)."""

    settings = result["settings"]
    lines = [
        f"# Scalability: {result['sweep_dir']}",
        "",
        f"- each run's `{settings['checkpoint']}`, mean ± std over seeds (each run: the mean of "
        f"{settings['trials']} trials, evaluation seed {settings['seed']}), under what the robots execute",
        "- interaction ratio: the tracking error of the robots against the expert over that of the task's "
        "no-interaction reference (1: no better than robots that ignore each other; 0: perfect imitation)",
        f"- runs evaluated: {len(result['runs'])}; without a result: {len(result['missing'])}"
        + (f"; only the runs matching `{settings['only']}`" if settings.get("only") else ""),
        "",
    ]
    rows = result["rows"]
    for task, backbone in sorted({(row["task"], row["backbone"]) for row in rows}):
        chosen = [row for row in rows if row["task"] == task and row["backbone"] == backbone]
        lines += [f"## {task} ({backbone})", ""]
        for metric, title in REPORT_TABLES:
            lines += [f"{title}:", "", format_table(_size_table(chosen, metric)), ""]
    if not rows:
        lines += ["No run could be evaluated.", ""]
    if result["missing"]:
        lines += ["## Runs without a result", ""]
        lines += [f"- {name}: {reason}" for name, reason in result["missing"].items()]
        lines.append("")
    if result["skipped_team_sizes"]:
        lines += ["## Team sizes a run could not be evaluated at", ""]
        for name, reasons in result["skipped_team_sizes"].items():
            lines += [f"- {name}, n = {n}: {reason}" for n, reason in reasons.items()]
        lines.append("")
    lines += ["Cells: mean ± std over runs (number of runs). The full rows are in scalability.csv.", ""]
    return "\n".join(lines)


__all__ = ["SCALABILITY_ROBOTS", "aggregate", "format_csv", "format_markdown", "scalability"]
