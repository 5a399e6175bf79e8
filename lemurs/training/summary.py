"""What a run writes when it ends: ``summary.json`` (fit) and ``results.json`` (validate, test).

Both are written whether the run completed or failed (``status``, ``error``); a resumed fit
keeps what the run recorded before (:func:`lemurs.training.resume.keep_recorded`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

import lightning.pytorch as pl
from lightning.pytorch.callbacks import ModelCheckpoint

from lemurs.files import atomic_write_text
from lemurs.numbers import finite_or_none
from lemurs.stopping import RunStopped
from lemurs.training.callbacks import RunRecorder
from lemurs.training.module import LemursModule
from lemurs.training.resume import keep_recorded
from lemurs.training.run_directory import RESULTS_FILE, SUMMARY_FILE, RunDirectory

__all__ = ["SUMMARY_KEYS", "error_message", "write_fit_summary", "write_results"]

SUMMARY_KEYS = (
    "task",
    "backbone",
    "robots",
    "seed",
    "data_seed",
    "parameters",
    "steps",
    "best_val_loss",
    "best_by",
    "best_score",
    "final_val_loss",
    "untrained_val_loss",
    "wall_time_s",
    "status",
    "error",
    "run_dir",
)


def error_message(error: BaseException | None, interrupted: bool) -> str | None:
    """``"stopped by SIGTERM"`` (or SIGINT) for a command asked to stop (:mod:`lemurs.stopping`),
    ``"interrupted"`` for Ctrl-C (or the exit Lightning turns it into), else ``"Type: message"``."""
    if error is None:
        return None
    if isinstance(error, RunStopped):
        return str(error)
    if isinstance(error, KeyboardInterrupt) or (isinstance(error, SystemExit) and interrupted):
        return "interrupted"
    return f"{type(error).__name__}: {error}"


def write_fit_summary(
    run: RunDirectory,
    trainer: pl.Trainer,
    recorder: RunRecorder,
    model: LemursModule,
    best_by: str,
    best: ModelCheckpoint | None,
    error: BaseException | None,
    tuning: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Write and return ``summary.json`` (the keys of :data:`SUMMARY_KEYS`).

    ``best_by`` is the metric that chose ``best.ckpt``, ``best`` its checkpoint callback;
    ``tuning`` the record of the closed-loop tuning stage, when the run had one
    (:func:`lemurs.training.tuning_stage.tune_run`), kept under ``"tuning"``.
    """
    metadata = recorder.metadata
    final = trainer.callback_metrics.get("val_loss")
    summary = {
        "task": metadata["task"],
        "backbone": metadata["backbone"],
        "robots": metadata["robots"],
        "seed": metadata["seed"],
        "data_seed": metadata["data_seed"],
        "parameters": model.policy.num_parameters(),
        "steps": int(trainer.global_step),
        "best_val_loss": finite_or_none(model.best_val_loss),
        "best_by": best_by,
        "best_score": finite_or_none(best.best_model_score) if best is not None else None,
        "final_val_loss": finite_or_none(final),
        "untrained_val_loss": finite_or_none(recorder.untrained_val_loss),
        "wall_time_s": round(recorder.wall_time(), 3),
        "status": "completed" if error is None and not trainer.interrupted else "failed",
        "error": error_message(error, trainer.interrupted) or ("interrupted" if trainer.interrupted else None),
        "run_dir": str(run.path.resolve()),
    }
    if tuning is not None:
        summary["tuning"] = dict(tuning)
    if run.resumed:
        summary = keep_recorded(summary, run.path / SUMMARY_FILE)
    _write_json(run.path / SUMMARY_FILE, summary)
    return summary


def write_results(
    run: RunDirectory,
    recorder: RunRecorder,
    model: LemursModule,
    subcommand: str,
    checkpoint: str | None,
    results: Any,
    error: BaseException | None,
    interrupted: bool,
) -> dict[str, Any]:
    """Write and return ``results.json`` of ``lemurs validate`` / ``test`` (``results``: the trainer's)."""
    metadata = recorder.metadata
    metrics = {}
    for entry in results or []:
        metrics.update({key: finite_or_none(value) for key, value in entry.items()})
    summary = {
        "subcommand": subcommand,
        "checkpoint": checkpoint,
        "task": metadata["task"],
        "backbone": metadata["backbone"],
        "robots": metadata["robots"],
        "seed": metadata["seed"],
        "data_seed": metadata["data_seed"],
        "parameters": model.policy.num_parameters(),
        "metrics": metrics,
        "status": "completed" if error is None else "failed",
        "error": error_message(error, interrupted),
        "run_dir": str(run.path.resolve()),
    }
    _write_json(run.path / RESULTS_FILE, summary)
    return summary


def _write_json(path: Path, payload: Mapping[str, Any]) -> None:
    atomic_write_text(path, json.dumps(payload, indent=2) + "\n")
