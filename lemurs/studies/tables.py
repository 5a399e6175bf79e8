"""The tables of the studies: :func:`format_table` (the evaluation and scalability reports, the
benchmarks) and the comparison's tables of a sweep (:func:`markdown_table`, :func:`csv_text`)."""

from __future__ import annotations

import csv
import io
import math
from typing import Any


def format_table(rows: list[dict[str, Any]]) -> str:
    """A markdown table of ``rows`` (columns in first-seen order)."""
    if not rows:
        return "(no rows)"
    columns: list[str] = []
    for row in rows:
        columns += [key for key in row if key not in columns]

    def cell(value: Any) -> str:
        if isinstance(value, float):
            return f"{value:.4g}"
        return str(value)

    body = [[cell(row.get(column, "")) for column in columns] for row in rows]
    widths = [max(len(column), *(len(line[k]) for line in body)) for k, column in enumerate(columns)]
    lines = ["| " + " | ".join(c.ljust(w) for c, w in zip(columns, widths)) + " |"]
    lines.append("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    lines += ["| " + " | ".join(c.ljust(w) for c, w in zip(line, widths)) + " |" for line in body]
    return "\n".join(lines)


def format_number(value: Any) -> str:
    """A table cell: floats to 4 significant digits (scientific when tiny or huge), NaN and None empty."""
    if value is None:
        return ""
    if isinstance(value, float):
        if math.isnan(value):
            return ""
        return f"{value:.3e}" if (value != 0 and (abs(value) < 1e-2 or abs(value) >= 1e4)) else f"{value:.4g}"
    return str(value)


def mean_pm(mean: float, std: float) -> str:
    """``mean ± std`` (empty for a NaN mean; the mean alone for a NaN std)."""
    if math.isnan(mean):
        return ""
    return format_number(mean) + (f" ± {format_number(std)}" if not math.isnan(std) else "")


def markdown_table(rows: list[dict[str, Any]], columns: list[tuple[str, Any]]) -> str:
    """A markdown table of ``rows`` with ``columns`` ``(title, key)``; a callable key computes the cell from the row."""
    header = "| " + " | ".join(title for title, _ in columns) + " |"
    rule = "|" + "|".join("---" for _ in columns) + "|"
    lines = [header, rule]
    for row in rows:
        lines.append("| " + " | ".join(format_number(row.get(key)) if not callable(key) else key(row) for _, key in columns) + " |")
    return "\n".join(lines)


def csv_text(rows: list[dict[str, Any]]) -> str:
    """``rows`` as CSV (the first row's keys as the header; NaN cells empty)."""
    buffer = io.StringIO()
    if rows:
        writer = csv.DictWriter(buffer, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()})
    return buffer.getvalue()


__all__ = ["csv_text", "format_number", "format_table", "markdown_table", "mean_pm"]
