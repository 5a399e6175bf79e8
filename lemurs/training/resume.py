"""Resuming a run without losing what it recorded (``lemurs fit --ckpt_path last``).

* :func:`refuse_finished_run` — a run whose checkpoint is already at ``max_steps`` (and that
  wrote its summary) is left exactly as it is: :class:`RunAlreadyFinished` says so.
* :func:`keep_recorded` — a resumed run's summary keeps the lowest ``best_val_loss`` and the
  values the earlier summary had where the resumed part recorded none.
* :func:`existing_runs` — the runs of a run root, for the error of a mistyped ``--run_name``.
"""

from __future__ import annotations

import difflib
import json
import os
from pathlib import Path
from typing import Any


class RunAlreadyFinished(Exception):
    """``--ckpt_path last`` on a run that already reached ``max_steps``: nothing is changed.

    Attributes:
        run_dir: the run directory; summary: its summary as it was.
    """

    def __init__(self, run_dir: Path, step: int, max_steps: int, summary_file: str) -> None:
        self.run_dir = run_dir
        self.summary = json.loads((run_dir / summary_file).read_text())
        super().__init__(
            f"run {run_dir} already reached max_steps ({step} of {max_steps}); nothing changed "
            f"(raise --trainer.max_steps to train it further)"
        )


def refuse_finished_run(run: Any, max_steps: Any, summary_file: str) -> None:
    """Raise :class:`RunAlreadyFinished` when a resumed ``run`` with a summary is at ``max_steps``.

    ``run`` is a :class:`lemurs.training.run_directory.RunDirectory`.
    """
    if not run.resumed or run.checkpoint is None or not isinstance(max_steps, int) or max_steps <= 0:
        return
    if run.resume_step >= max_steps and (run.path / summary_file).is_file():
        raise RunAlreadyFinished(run.path, run.resume_step, max_steps, summary_file)


def keep_recorded(summary: dict[str, Any], previous_path: Path) -> dict[str, Any]:
    """A resumed run's summary never loses what the earlier one recorded (lowest best, last final)."""
    try:
        previous = json.loads(previous_path.read_text())
    except (OSError, ValueError):
        return summary
    bests = [v for v in (summary.get("best_val_loss"), previous.get("best_val_loss")) if isinstance(v, (int, float))]
    merged = dict(summary, best_val_loss=min(bests) if bests else None)
    for key in ("final_val_loss", "untrained_val_loss"):
        if merged.get(key) is None:
            merged[key] = previous.get(key)
    if isinstance(previous.get("wall_time_s"), (int, float)):
        merged["wall_time_s"] = max(merged["wall_time_s"], previous["wall_time_s"])
    return merged


def existing_runs(run_root: str | os.PathLike, run_name: str, checkpoint_dir: str) -> str:
    """``existing runs: a, b (did you mean 'a'?)`` (folders with a ``checkpoint_dir``), for an error."""
    root = Path(run_root)
    names = sorted(p.name for p in root.iterdir() if p.is_dir() and (p / checkpoint_dir).is_dir()) if root.is_dir() else []
    if not names:
        return "it holds no runs"
    close = difflib.get_close_matches(run_name, names, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return f"existing runs: {', '.join(names)}{hint}"
