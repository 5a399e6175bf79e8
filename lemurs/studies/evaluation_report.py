"""The report of ``lemurs evaluate``: JSON-ready values and the markdown (settings, the metric
table whose columns come from :data:`lemurs.studies.metric_table.METRIC_TABLE`, notes, pictures)."""

from __future__ import annotations

import os
from typing import Any

from torch import Tensor

from lemurs.numbers import finite_or_none
from lemurs.studies import metric_table
from lemurs.studies.tables import format_table


def jsonable(value: Any) -> Any:
    """``value`` with tuples as lists, paths as strings and non-finite floats as ``None``."""
    if isinstance(value, dict):
        return {str(key): jsonable(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(item) for item in value]
    if isinstance(value, float):
        return finite_or_none(value)
    if isinstance(value, (str, int, bool)) or value is None:
        return value
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, Tensor) and value.numel() == 1:
        return jsonable(value.item())
    return repr(value)


def format_cell(summary: dict[str, Any] | None, kind: str) -> str:
    """``mean ± std`` of a :func:`lemurs.studies.metrics.summarise` dict (``–`` when nothing is finite)."""
    if not summary or summary.get("mean") is None:
        return "–"
    mean, std = summary["mean"], summary.get("std") or 0.0
    if kind == "percent":  # one decimal: 98.6 % is not rounded up to 99 %
        return f"{100 * mean:.1f} %"
    if kind == "diverged":
        return f"{round(mean * summary['total'])}/{summary['total']}"
    text = f"{mean:.3g} ± {std:.2g}" if kind == "float" else f"{mean:.1f} ± {std:.1f}"
    if summary["count"] < summary["total"]:
        text += f" ({summary['count']}/{summary['total']})"
    return text


def evaluation_rows(report: dict[str, Any]) -> list[dict[str, str]]:
    """One table row per team size (skipped sizes say so)."""
    rows = []
    for record in report["team_sizes"]:
        row = {"n": str(record["robots"])}
        columns = metric_table.table_columns()
        if record["status"] != "evaluated":
            for header, _, _ in columns:
                row[header] = "skipped" if header == columns[0][0] else ""
        else:
            for header, metric, kind in columns:
                row[header] = format_cell(record["metrics"].get(metric), kind)
        rows.append(row)
    return rows


def format_markdown(report: dict[str, Any]) -> str:
    """The report as markdown: settings, the table, missing team sizes, notes and files."""
    settings = report["settings"]
    lines = [
        f"# Evaluation: {report['task']}, {report['backbone']} trained with n = {report['trained_robots']}",
        "",
        f"- checkpoint: `{report['checkpoint']}`" if report.get("checkpoint") else "- checkpoint: (policy object)",
        f"- parameters: {report['parameters']}; works for any team size: {'yes' if report['any_team_size'] else 'no'}",
        f"- {settings['trials']} trials per team size from seeded evaluation starts (seed {settings['seed']}); "
        f"horizon {settings['horizon_s']:g} s = {settings['steps']} steps of {settings['step_s']:g} s; "
        f"learned rollouts: what the robots execute (ṗ = v, v̇ = u), {settings['solver']} solver; "
        f"head structure {settings.get('structure', 'paper')}, trained on the {settings.get('trained_dynamics', 'robots')} dynamics",
        f"- close pairs: closer than {settings['collision_distance_m']:g} m; goal reached: within "
        f"{settings['goal_tolerance_m']:g} m (goal reference: {settings['goal_reference']})",
        "- cells: mean ± std over trials; (k/N) when only k of N trials are finite",
    ]
    task_options = {k: v for k, v in (report.get("task_config") or {}).items() if k not in ("name", "robots")}
    if task_options:
        lines.append("- task options: " + ", ".join(f"{k} {v}" for k, v in task_options.items()))
    lines += [
        "",
        format_table(evaluation_rows(report)),
        "",
    ]
    desired = [r for r in report["team_sizes"] if r.get("desired_flow")]
    if desired:
        lines += ["## Desired flow (extra: not what the robots execute)", ""]
        lines += [
            f"- n = {r['robots']}: final distance {format_cell(r['desired_flow']['final_distance'], 'float')} m "
            "under ẋ = (J − R)∇H, the flow this policy was trained on"
            for r in desired
        ]
        lines.append("")
    if report["missing"]:
        lines += ["## Missing team sizes", ""]
        lines += [f"- n = {n}: {reason}" for n, reason in report["missing"].items()]
        lines.append("")
    if report["notes"]:
        lines += ["## Notes", ""]
        lines += [f"- {note}" for note in report["notes"]]
        lines.append("")
    lines += ["## Definitions", ""]
    headers = {metric: header for header, metric, _ in metric_table.table_columns()}
    lines += [
        f"- {headers[name]} (`{name}`): {text}" for name, text in report["definitions"].items() if name in headers
    ]
    lines += ["", "Every metric, with the per-trial values, is in evaluation.json.", ""]
    pictures = {k: v for k, v in report.get("files", {}).items() if k not in {"json", "markdown"}}
    if pictures:
        lines += ["## Pictures", ""]
        for kind, value in pictures.items():
            names = value.values() if isinstance(value, dict) else [value]
            lines += [f"- {kind}: " + ", ".join(f"[{name}]({name})" for name in names)]
        lines.append("")
    return "\n".join(lines)


__all__ = ["evaluation_rows", "format_cell", "format_markdown", "jsonable"]
