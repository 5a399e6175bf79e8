"""The sweep directory: its index (``index.json``, ``index.csv``), the runs' summaries, the lock
that keeps it to one ``lemurs sweep`` at a time, and earlier attempts kept aside (never deleted).

:func:`load_index` and :func:`read_summary` are what the studies read (``lemurs compare``,
the scalability study, the closed-loop benchmark).
"""

from __future__ import annotations

import contextlib
import csv
import io
import itertools
import json
import os
import re
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterator

from filelock import FileLock, Timeout

from lemurs.files import atomic_write_text
from lemurs.studies.sweep.errors import SweepError

STATUSES = ("pending", "running", "completed", "failed", "interrupted", "skipped")
#: The numbers of a run's ``summary.json`` that its index entry keeps (``best_score``: the
#: metric that chose ``best.ckpt``, the closed-loop validation by default; ``tuned_final_distance``:
#: the tuning stage's policy on the same starts, from ``summary["tuning"]``, where the run had one).
METRIC_KEYS = (
    "best_val_loss",
    "best_score",
    "tuned_final_distance",
    "final_val_loss",
    "untrained_val_loss",
    "parameters",
    "steps",
    "wall_time_s",
    "robots",
    "data_seed",
)

INDEX_COLUMNS = (
    "name",
    "task",
    "backbone",
    "seed",
    "overrides",
    "status",
    *METRIC_KEYS,
    "options",
    "configs",
    "error",
    "returncode",
    "attempts",
    "started",
    "finished",
    "duration_s",
    "run_dir",
    "log",
)


def now() -> str:
    """The current UTC time, ISO 8601 to the second."""
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _json_default(value: Any) -> str:
    return str(value)  # paths and other plain values


def read_summary(run_dir: Path) -> dict[str, Any] | None:
    """The run's ``summary.json`` (None when absent or unreadable)."""
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    return summary if isinstance(summary, dict) else None


def load_index(sweep_dir: str | os.PathLike) -> dict[str, Any]:
    """``SWEEP_DIR/index.json``: ``{"name", "spec", "sweep_dir", "updated", "counts", "runs": [...]}``.

    Each run entry has ``name, task, backbone, seed, overrides, options, configs, command,
    status, run_dir, log, metrics`` (the ``summary.json`` numbers), ``error``, ``returncode``,
    ``attempts``, ``started``, ``finished``, ``duration_s``.
    """
    path = Path(sweep_dir) / "index.json"
    if not path.is_file():
        raise SweepError(f"{str(sweep_dir)!r} is not a sweep directory (no index.json); run 'lemurs sweep SPEC.yaml' first")
    try:
        index = json.loads(path.read_text())
    except ValueError as error:
        raise SweepError(f"{str(path)!r} is not valid JSON: {error}") from None
    if not isinstance(index, dict) or not isinstance(index.get("runs"), list):
        raise SweepError(f"{str(path)!r} is not a lemurs sweep index (no 'runs' list)")
    return index


def _csv_cell(value: Any) -> Any:
    if isinstance(value, (dict, list)):
        return json.dumps(value, sort_keys=False)
    return "" if value is None else value


def write_index(sweep_dir: Path, index: dict[str, Any]) -> None:
    """Rewrite ``index.json`` and ``index.csv`` atomically (``updated`` and ``counts`` refreshed)."""
    index["updated"] = now()
    counts = {status: 0 for status in STATUSES}
    for entry in index["runs"]:
        counts[entry["status"]] = counts.get(entry["status"], 0) + 1
    index["counts"] = counts
    atomic_write_text(sweep_dir / "index.json", json.dumps(index, indent=2, default=_json_default) + "\n")
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(INDEX_COLUMNS), extrasaction="ignore")
    writer.writeheader()
    for entry in index["runs"]:
        row = {key: _csv_cell(entry.get(key)) for key in INDEX_COLUMNS}
        for key in METRIC_KEYS:
            row[key] = _csv_cell((entry.get("metrics") or {}).get(key))
        writer.writerow(row)
    atomic_write_text(sweep_dir / "index.csv", buffer.getvalue())


@contextlib.contextmanager
def sweep_lock(sweep_dir: Path) -> Iterator[None]:
    """One ``lemurs sweep`` per sweep directory at a time (a file lock on ``SWEEP_DIR/.lock``,
    which holds the owner's pid); :class:`SweepError` when another sweep holds it."""
    sweep_dir.mkdir(parents=True, exist_ok=True)
    path = sweep_dir / ".lock"
    lock = FileLock(path, timeout=0)
    try:
        lock.acquire()
    except Timeout:
        try:
            owner = path.read_text().strip() or "unknown"
        except OSError:
            owner = "unknown"
        raise SweepError(
            f"another 'lemurs sweep' is running in {str(sweep_dir)!r} (pid {owner}); wait for it or use --sweep-dir"
        ) from None
    try:
        path.write_text(str(os.getpid()))
        yield
    finally:
        lock.release()


def set_aside(path: Path, label: str, folder: Path | None = None) -> Path | None:
    """Move ``path`` (an earlier attempt's directory or log, an earlier spec) to
    ``folder/NAME.{label}-K`` (``NAME.{label}-K.log`` for a file ``NAME.log``); never delete."""
    if not path.exists():
        return None
    folder = folder or path.parent
    folder.mkdir(parents=True, exist_ok=True)
    base, extension = (path.name, "") if path.is_dir() else (path.stem, path.suffix)
    for number in itertools.count(1):
        target = folder / f"{base}.{label}-{number}{extension}"
        if not target.exists():
            os.replace(path, target)
            return target
    raise AssertionError("unreachable")


_ERROR_LINE = re.compile(r"(\berror\b|^\s*\w+(Error|Exception|Diverged)\b)", re.IGNORECASE)


def failure_reason(log: Path, limit: int = 300) -> str:
    """The most telling line of a failed run's log: its last error message (``... error: ...``
    or a traceback's final ``SomethingError: ...``), else its last line."""
    try:
        lines = [line.strip() for line in log.read_text(errors="replace").splitlines()]
    except OSError:
        return ""
    lines = [line for line in lines if line and not line.startswith("# lemurs sweep")]
    for line in reversed(lines):
        if _ERROR_LINE.search(line):
            return line[:limit]
    return lines[-1][:limit] if lines else ""


__all__ = ["INDEX_COLUMNS", "METRIC_KEYS", "STATUSES", "failure_reason", "load_index", "now", "read_summary", "set_aside", "sweep_lock", "write_index"]
