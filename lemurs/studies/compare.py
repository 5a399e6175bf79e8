"""``lemurs compare SWEEP_DIR``: learning curves and tables of a sweep, offline.

Reads every run of a sweep (``SWEEP_DIR/index.json`` written by ``lemurs sweep``; without an
index, every run directory below ``SWEEP_DIR`` holding a ``metrics.csv``) — each run's
``metrics.csv`` (Lightning's CSV logger) and ``summary.json`` — and writes to ``--out``
(default ``SWEEP_DIR/compare``):

- ``curves.png``: the validation loss (``--metric``) against the training step, mean ± one
  standard deviation across seeds for every backbone (and override variant), one panel per
  task, log scale — the paper's Fig. 3 (left). Each curve starts at the untrained policy's
  validation loss (``untrained_val_loss``, logged at step 0) when the metric is ``val_loss``.
- ``comparison.md``: a markdown table per (task, backbone[, variant]) group — best and final
  validation loss mean ± std over seeds, parameter count, steps, wall time, and, where runs
  ended with the closed-loop tuning stage, the final distance to the goals of ``best.ckpt`` and
  ``tuned.ckpt`` on the closed-loop validation starts (``summary.json["tuning"]``) and, for runs
  evaluated in closed loop (``<run_dir>/evaluation/evaluation.json``), the interaction ratio per
  team size — and one row per run (with the tracking errors and close pairs per size in ``runs.csv``).
- ``groups.csv`` and ``runs.csv``: the same tables as CSV (mean and std in separate columns).

Best is the minimum of the metric over the logged steps, final its last logged value; the
standard deviation is the sample standard deviation over seeds (ddof = 1, empty for one
seed). Runs that did not complete are listed in the run table with their status and left
out of the groups unless ``--include-failed``.

With wandb online (``lemurs fit --wandb_mode online``), the same runs carry the wandb group
``{task}/{backbone}`` and the name ``{task}-{backbone}-s{seed}``, so grouping the project's
runs by group in the wandb UI shows the same mean ± std comparison; this command needs no
network and works on the offline files alone.

Python: :func:`compare` (the verb), :func:`collect_runs`, :func:`read_curve`.
"""

from __future__ import annotations

import csv
import json
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import yaml

from lemurs.files import atomic_write_text, atomic_write_with
from lemurs.studies.tables import csv_text, markdown_table, mean_pm
from lemurs.studies.sweep.index import load_index, read_summary
from lemurs.verb_parser import VerbParser, parse_or_exit_code

UNTRAINED_COLUMN = "untrained_val_loss"


class CompareError(ValueError):
    """A sweep directory that cannot be compared (no runs, no such metric, ...)."""


@dataclass
class RunRecord:
    """One run of a sweep as :func:`compare` sees it.

    ``variant`` names the run's override axes (``hidden_features=[8, 8], j_form=general``);
    runs that differ only in their seed share (task, backbone, variant).
    """

    name: str
    task: str
    backbone: str
    seed: int | None
    variant: str
    status: str
    run_dir: Path
    summary: dict[str, Any] = field(default_factory=dict)


def _variant(overrides: Mapping[str, Any] | None) -> str:
    if not overrides:
        return ""
    return ", ".join(f"{key.split('.')[-1]}={json.dumps(value) if not isinstance(value, str) else value}" for key, value in overrides.items())


def _from_config(run_dir: Path) -> dict[str, Any]:
    """task, backbone and seed from a run's ``config.yaml`` (when it has no summary)."""
    try:
        config = yaml.safe_load((run_dir / "config.yaml").read_text()) or {}
    except (OSError, yaml.YAMLError):
        return {}
    return {
        "task": (config.get("data") or {}).get("task"),
        "backbone": (config.get("model") or {}).get("backbone"),
        "seed": config.get("seed_everything"),
    }


def collect_runs(sweep_dir: str | os.PathLike) -> list[RunRecord]:
    """The runs of a sweep directory, in index order (or sorted by name without an index)."""
    sweep_dir = Path(sweep_dir)
    if not sweep_dir.is_dir():
        raise CompareError(f"sweep directory {str(sweep_dir)!r} does not exist")
    records: list[RunRecord] = []
    if (sweep_dir / "index.json").is_file():
        for entry in load_index(sweep_dir)["runs"]:
            run_dir = Path(entry.get("run_dir") or "")
            if not run_dir.is_dir():  # a sweep directory moved elsewhere
                run_dir = sweep_dir / "runs" / entry["name"]
            records.append(
                RunRecord(
                    name=entry["name"],
                    task=entry["task"],
                    backbone=entry["backbone"],
                    seed=entry.get("seed"),
                    variant=_variant(entry.get("overrides")),
                    status=entry.get("status", "unknown"),
                    run_dir=run_dir,
                    summary=read_summary(run_dir) or {},
                )
            )
        return records
    candidates = sorted({path.parent for path in sweep_dir.glob("*/metrics.csv")} | {path.parent for path in sweep_dir.glob("runs/*/metrics.csv")})
    for run_dir in candidates:
        summary = read_summary(run_dir) or {}
        fallback = _from_config(run_dir)
        task = summary.get("task") or fallback.get("task")
        backbone = summary.get("backbone") or fallback.get("backbone")
        if not task or not backbone:
            continue
        records.append(
            RunRecord(
                name=run_dir.name,
                task=task,
                backbone=backbone,
                seed=summary.get("seed", fallback.get("seed")),
                variant="",
                status=summary.get("status", "unknown"),
                run_dir=run_dir,
                summary=summary,
            )
        )
    if not records:
        raise CompareError(
            f"{str(sweep_dir)!r} has no index.json and no run directories with metrics.csv; "
            "pass a directory made by 'lemurs sweep' (or one holding 'lemurs fit' run directories)"
        )
    return records


def read_columns(path: Path) -> list[str]:
    with open(path, newline="") as handle:
        return next(csv.reader(handle), [])


def read_curve(metrics_csv: str | os.PathLike, metric: str = "val_loss", include_untrained: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(steps, values)`` of ``metric`` in a Lightning ``metrics.csv``, sorted by step.

    Rows without the metric are skipped; a step logged twice (a resumed run) keeps its last
    value. With ``include_untrained`` and ``metric == "val_loss"``, the untrained policy's
    ``untrained_val_loss`` row is the curve's first point.
    """
    by_step: dict[int, float] = {}
    untrained: dict[int, float] = {}
    with open(metrics_csv, newline="") as handle:
        for row in csv.DictReader(handle):
            step_text = row.get("step")
            if step_text in (None, ""):
                continue
            step = int(float(step_text))
            value = row.get(metric)
            if value not in (None, ""):
                by_step[step] = float(value)
            if include_untrained and metric == "val_loss" and row.get(UNTRAINED_COLUMN) not in (None, ""):
                untrained[step] = float(row[UNTRAINED_COLUMN])
    for step, value in untrained.items():
        by_step.setdefault(step, value)
    steps = np.array(sorted(by_step), dtype=np.int64)
    return steps, np.array([by_step[s] for s in steps], dtype=np.float64)


def _std(values: Sequence[float]) -> float:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.std(finite, ddof=1)) if len(finite) >= 2 else float("nan")


def _by_size(key: str) -> tuple[str, int]:
    """Sort ``{name}_n{n}[_mean]`` keys by name, then numerically by n."""
    name, _, rest = key.rpartition("_n")
    return name, int(rest.split("_")[0]) if rest.split("_")[0].isdigit() else 0


def _mean(values: Sequence[float]) -> float:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


#: Run-table keys from a tuned run's ``summary.json["tuning"]``, with their column titles.
TUNING_COLUMNS = {
    "imitation_final_distance": "best.ckpt closed-loop final distance (m)",
    "tuned_final_distance": "tuned.ckpt closed-loop final distance (m)",
}


def _number(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return float("nan")


#: The closed-loop measures a run's evaluation (``<run_dir>/evaluation/evaluation.json``, written by
#: ``lemurs evaluate`` or the scalability study) adds to its rows, per team size n, as ``{name}_n{n}``.
CLOSED_LOOP_MEASURES = ("interaction_ratio", "tracking_error", "reference_tracking_error", "close_pairs", "expert_close_pairs")


def closed_loop_measures(run_dir: Path) -> dict[str, float]:
    """``{name}_n{n}`` of :data:`CLOSED_LOOP_MEASURES` from the run's ``evaluation/evaluation.json``
    (trial means per evaluated team size); empty when the run has no readable evaluation."""
    path = run_dir / "evaluation" / "evaluation.json"
    try:
        report = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    measures: dict[str, float] = {}
    for entry in report.get("team_sizes", []) if isinstance(report, dict) else []:
        if entry.get("status") != "evaluated":
            continue
        for name in CLOSED_LOOP_MEASURES:
            value = (entry.get("metrics", {}).get(name) or {}).get("mean")
            measures[f"{name}_n{entry['robots']}"] = _number(value)
    return measures


def _run_row(record: RunRecord, metric: str, curve: tuple[np.ndarray, np.ndarray] | None) -> dict[str, Any]:
    summary = record.summary
    best = final = float("nan")
    if curve is not None:
        steps, values = read_curve(record.run_dir / "metrics.csv", metric, include_untrained=False)
        if len(values):
            best, final = float(np.nanmin(values)), float(values[-1])
    if math.isnan(best) and metric == "val_loss":
        best, final = _number(summary.get("best_val_loss")), _number(summary.get("final_val_loss"))
    steps_done = summary.get("steps")
    if steps_done is None and curve is not None and len(curve[0]):
        steps_done = int(curve[0][-1])
    return {
        "name": record.name,
        "task": record.task,
        "backbone": record.backbone,
        "variant": record.variant,
        "seed": record.seed,
        "status": record.status,
        f"best_{metric}": best,
        f"final_{metric}": final,
        "untrained_val_loss": _number(summary.get("untrained_val_loss")),
        "parameters": summary.get("parameters"),
        "steps": steps_done,
        "wall_time_s": _number(summary.get("wall_time_s")),
        "imitation_final_distance": _number((summary.get("tuning") or {}).get("imitation_final_distance")),
        "tuned_final_distance": _number((summary.get("tuning") or {}).get("tuned_final_distance")),
        **closed_loop_measures(record.run_dir),
        "run_dir": str(record.run_dir),
    }


def _aggregate(curves: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and sample std across runs at every step some run logged (runs missing a step are skipped there)."""
    steps = np.array(sorted({int(s) for curve_steps, _ in curves for s in curve_steps}), dtype=np.int64)
    table = np.full((len(curves), len(steps)), np.nan)
    position = {int(s): i for i, s in enumerate(steps)}
    for row, (curve_steps, values) in enumerate(curves):
        for s, v in zip(curve_steps, values):
            table[row, position[int(s)]] = v
    counts = np.sum(np.isfinite(table), axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.nanmean(np.where(np.isfinite(table), table, np.nan), axis=0)
        std = np.where(counts >= 2, np.nanstd(table, axis=0, ddof=1) if len(curves) >= 2 else 0.0, 0.0)
    return steps, mean, np.nan_to_num(std)


def _plot(
    path: Path,
    title: str,
    metric: str,
    tasks: list[str],
    groups: list[dict[str, Any]],
    curves: dict[tuple[str, str, str], list[tuple[np.ndarray, np.ndarray]]],
) -> None:
    """One log-scale panel per task, one mean ± std band per group; one legend below the panels
    (a group has the same colour in every panel)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(dict.fromkeys((g["backbone"], g["variant"]) for g in groups))
    palette = plt.get_cmap("tab10" if len(labels) <= 10 else "tab20")
    colours = {label: palette(i % palette.N) for i, label in enumerate(labels)}
    columns = len(labels) if len(labels) <= 4 else 2
    legend_rows = math.ceil(len(labels) / columns)
    width = max(5.0 * len(tasks), 8.0)
    height = 3.8 + 0.22 * legend_rows
    figure, axes = plt.subplots(1, len(tasks), figsize=(width, height), squeeze=False)
    handles: dict[tuple[str, str], Any] = {}
    for axis, task in zip(axes[0], tasks):
        seeds: set[int] = set()
        for group in (g for g in groups if g["task"] == task):
            key = (group["task"], group["backbone"], group["variant"])
            runs = [c for c in curves.get(key, []) if len(c[0])]
            if not runs:
                continue
            steps, mean, std = _aggregate(runs)
            keep = np.isfinite(mean) & (mean > 0)
            if not keep.any():
                continue
            seeds.add(len(runs))
            steps, mean, std = steps[keep], mean[keep], std[keep]
            colour = colours[(group["backbone"], group["variant"])]
            (line,) = axis.plot(steps, mean, color=colour, linewidth=1.6, marker="o" if len(steps) < 12 else None, markersize=3)
            handles[(group["backbone"], group["variant"])] = line
            if len(runs) >= 2:
                lower = np.maximum(mean - std, mean * 1e-3)  # a log axis cannot show <= 0
                axis.fill_between(steps, lower, mean + std, color=colour, alpha=0.2, linewidth=0)
        counts = sorted(seeds)
        if counts:
            runs_text = f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
            axis.set_title(f"{task} (mean ± std over {runs_text} seeds)", fontsize=10)
            axis.set_yscale("log")
        else:
            axis.set_title(task, fontsize=10)
            axis.text(0.5, 0.5, "no completed runs", transform=axis.transAxes, ha="center", va="center")
        axis.set_xlabel("training step")
        axis.set_ylabel(("validation loss" if metric == "val_loss" else metric) + " (log scale)")
        axis.grid(True, which="both", alpha=0.3)
    ordered = [label for label in labels if label in handles]
    figure.legend(
        [handles[label] for label in ordered],
        [backbone + (f" [{variant}]" if variant else "") for backbone, variant in ordered],
        loc="lower center",
        ncol=columns,
        fontsize=8,
        frameon=False,
    )
    figure.suptitle(title)
    figure.tight_layout(rect=(0, (0.2 * legend_rows + 0.05) / height, 1, 1))
    try:
        atomic_write_with(path, lambda temporary: figure.savefig(temporary, dpi=120))
    finally:
        plt.close(figure)


def compare(
    sweep_dir: str | os.PathLike,
    *,
    out: str | os.PathLike | None = None,
    metric: str = "val_loss",
    include_failed: bool = False,
) -> dict[str, Any]:
    """Write ``curves.png``, ``comparison.md``, ``groups.csv`` and ``runs.csv`` for a sweep.

    Args:
        sweep_dir: a directory made by ``lemurs sweep`` (or one holding run directories).
        out: output directory (default ``SWEEP_DIR/compare``).
        metric: a ``metrics.csv`` column (``val_loss``, ``val_loss_per_robot``, ``train_loss``).
        include_failed: also aggregate runs that did not complete.

    Returns:
        ``{"figure", "markdown", "groups_csv", "runs_csv"}`` paths and the ``groups`` and
        ``runs`` rows.
    """
    sweep_dir = Path(sweep_dir)
    records = collect_runs(sweep_dir)
    out_dir = Path(out) if out is not None else sweep_dir / "compare"

    available: set[str] = set()
    curves: dict[tuple[str, str, str], list[tuple[np.ndarray, np.ndarray]]] = {}
    run_rows: list[dict[str, Any]] = []
    used: list[RunRecord] = []
    for record in records:
        metrics_csv = record.run_dir / "metrics.csv"
        curve = None
        if metrics_csv.is_file():
            columns = read_columns(metrics_csv)
            available.update(columns)
            if metric in columns:
                curve = read_curve(metrics_csv, metric)
        run_rows.append(_run_row(record, metric, curve))
        if record.status == "completed" or (include_failed and curve is not None):
            used.append(record)
            if curve is not None:
                curves.setdefault((record.task, record.backbone, record.variant), []).append(curve)
    if available and metric not in available:
        raise CompareError(
            f"no run of {str(sweep_dir)!r} logged {metric!r}; metrics.csv columns: {', '.join(sorted(c for c in available if c not in ('epoch', 'step')))}"
        )
    if not used:
        statuses = ", ".join(sorted({r.status for r in records}))
        raise CompareError(
            f"no completed runs in {str(sweep_dir)!r} ({len(records)} runs: {statuses}); "
            "finish the sweep first or pass --include-failed"
        )

    tasks = list(dict.fromkeys(r.task for r in used))
    keys = list(dict.fromkeys((r.task, r.backbone, r.variant) for r in used))
    group_rows: list[dict[str, Any]] = []
    for task, backbone, variant in keys:
        members = [row for row, record in zip(run_rows, records) if record in used and (record.task, record.backbone, record.variant) == (task, backbone, variant)]
        best = [row[f"best_{metric}"] for row in members]
        final = [row[f"final_{metric}"] for row in members]
        wall = [row["wall_time_s"] for row in members]
        distances = {key: [row[key] for row in members] for key in TUNING_COLUMNS}
        measured = sorted({key for row in members for key in row if key.split("_n")[0] in CLOSED_LOOP_MEASURES}, key=_by_size)
        distances.update({key: [row.get(key, float("nan")) for row in members] for key in measured})
        parameters = sorted({row["parameters"] for row in members if row["parameters"] is not None})
        steps = [row["steps"] for row in members if row["steps"] is not None]
        group_rows.append(
            {
                "task": task,
                "backbone": backbone,
                "variant": variant,
                "runs": len(members),
                "seeds": " ".join(str(row["seed"]) for row in members),
                f"best_{metric}_mean": _mean(best),
                f"best_{metric}_std": _std(best),
                f"final_{metric}_mean": _mean(final),
                f"final_{metric}_std": _std(final),
                "parameters": parameters[0] if len(parameters) == 1 else ("/".join(map(str, parameters)) or None),
                "steps": int(round(_mean(steps))) if steps else None,
                "wall_time_s_mean": _mean(wall),
                "wall_time_s_std": _std(wall),
                **{f"{key}_{stat}": fn(values) for key, values in distances.items() for stat, fn in (("mean", _mean), ("std", _std))},
            }
        )

    name = sweep_dir.resolve().name
    if (sweep_dir / "index.json").is_file():
        name = load_index(sweep_dir).get("name") or name
    figure = out_dir / "curves.png"
    _plot(figure, f"sweep {name}: {metric}", metric, tasks, group_rows, curves)

    has_variant = any(row["variant"] for row in group_rows)
    group_columns: list[tuple[str, Any]] = [("task", "task"), ("backbone", "backbone")]
    if has_variant:
        group_columns.append(("variant", "variant"))
    group_columns += [
        ("runs", "runs"),
        (f"best {metric}", lambda r: mean_pm(r[f"best_{metric}_mean"], r[f"best_{metric}_std"])),
        (f"final {metric}", lambda r: mean_pm(r[f"final_{metric}_mean"], r[f"final_{metric}_std"])),
        ("parameters", "parameters"),
        ("steps", "steps"),
        ("wall time (s)", lambda r: mean_pm(r["wall_time_s_mean"], r["wall_time_s_std"])),
    ]
    ratios = sorted({key for row in group_rows for key in row if key.startswith("interaction_ratio_n") and key.endswith("_mean")}, key=_by_size)
    group_columns += [  # the closed-loop measure first among the run's results
        (f"interaction ratio n = {key[len('interaction_ratio_n'):-len('_mean')]}", lambda r, k=key[: -len("_mean")]: mean_pm(r.get(f"{k}_mean", float("nan")), r.get(f"{k}_std", float("nan"))))
        for key in ratios
    ]
    tuned = any(math.isfinite(row["tuned_final_distance"]) for row in run_rows)
    if tuned:
        group_columns += [(title, lambda r, k=key: mean_pm(r[f"{k}_mean"], r[f"{k}_std"])) for key, title in TUNING_COLUMNS.items()]
    run_columns: list[tuple[str, Any]] = [("run", "name"), ("task", "task"), ("backbone", "backbone")]
    if any(row["variant"] for row in run_rows):
        run_columns.append(("variant", "variant"))
    run_columns += [
        ("seed", "seed"),
        ("status", "status"),
        (f"best {metric}", f"best_{metric}"),
        (f"final {metric}", f"final_{metric}"),
        ("parameters", "parameters"),
        ("steps", "steps"),
        ("wall time (s)", "wall_time_s"),
    ]
    run_columns += [(f"interaction ratio n = {key[len('interaction_ratio_n'):-len('_mean')]}", key[: -len("_mean")]) for key in ratios]
    if tuned:
        run_columns += [(title, key) for key, title in TUNING_COLUMNS.items()]
    markdown = "\n".join(
        [
            f"# Sweep {name}: {metric}",
            "",
            f"Mean ± sample standard deviation over seeds; {len(used)} of {len(records)} runs aggregated"
            + ("" if include_failed else " (completed runs)")
            + ". Learning curves: `curves.png`.",
            "",
            "## Per task and backbone",
            "",
            markdown_table(group_rows, group_columns),
            "",
            "## Per run",
            "",
            markdown_table(run_rows, run_columns),
            "",
        ]
    )
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "comparison.md", markdown)
    atomic_write_text(out_dir / "groups.csv", csv_text(group_rows))
    atomic_write_text(out_dir / "runs.csv", csv_text(run_rows))
    return {
        "figure": figure,
        "markdown": out_dir / "comparison.md",
        "groups_csv": out_dir / "groups.csv",
        "runs_csv": out_dir / "runs.csv",
        "groups": group_rows,
        "runs": run_rows,
    }


def build_parser() -> VerbParser:
    """The parser of ``lemurs compare``."""
    parser = VerbParser(
        prog="lemurs compare",
        one_line_errors=False,
        description="Learning curves (mean ± std over seeds, one panel per task) and tables of a sweep, from its metrics.csv files.",
    )
    parser.add_argument("sweep_dir", help="a directory made by 'lemurs sweep' (or holding 'lemurs fit' run directories)")
    parser.add_argument("--out", help="output directory (default SWEEP_DIR/compare)")
    parser.add_argument("--metric", default="val_loss", help="metrics.csv column to compare (default val_loss)")
    parser.add_argument("--include-failed", action="store_true", help="also aggregate runs that did not complete")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``lemurs compare``: exit 0 on success, 2 with a one-line error otherwise."""
    args, code = parse_or_exit_code(build_parser(), argv)
    if code is not None:
        return code
    from lemurs.studies.sweep.errors import SweepError

    try:
        result = compare(args.sweep_dir, out=args.out, metric=args.metric, include_failed=args.include_failed)
    except (CompareError, SweepError) as error:
        print(f"lemurs compare: error: {error}", file=sys.stderr)
        return 2
    print(Path(result["markdown"]).read_text())
    print(f"wrote {result['figure']}, {result['markdown']}, {result['groups_csv']}, {result['runs_csv']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
