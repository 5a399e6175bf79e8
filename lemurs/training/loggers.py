"""The loggers of a run directory: ``metrics.csv`` (Lightning's CSVLogger) and wandb.

Both write into the run's own directory (``run_root/run_name``, see :mod:`lemurs.training`):

* :class:`RunCSVLogger` — Lightning's :class:`~lightning.pytorch.loggers.CSVLogger` writing
  ``metrics.csv`` directly in the run directory, with one row per logged step (the training
  and validation metrics of a step are merged into one row) and rows appended as soon as a
  step is complete, so that a run killed at any moment keeps its metrics up to the step
  before. On a resume it keeps the rows before the checkpoint's step and continues them (the
  stock logger deletes an existing ``metrics.csv``; this one never does: when rows after
  the checkpoint must go, the file as it was is kept as ``metrics-before-resume-<step>.csv``).
* :func:`create_wandb_logger` — Lightning's :class:`~lightning.pytorch.loggers.WandbLogger`,
  offline unless asked otherwise (:func:`resolve_wandb_mode`), files under ``run_dir/wandb``.
  Nothing here ever syncs a run.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

from lightning.fabric.loggers.logger import rank_zero_experiment
from lightning.fabric.utilities.cloud_io import get_filesystem
from lightning.pytorch.loggers import CSVLogger, WandbLogger
from lightning.pytorch.loggers.csv_logs import ExperimentWriter
from lightning.pytorch.utilities.rank_zero import rank_zero_only
from torch import Tensor

from lemurs.files import atomic_open

METRICS_FILE = "metrics.csv"
WANDB_MODES = ("offline", "online", "disabled")
#: Values of the ``WANDB_MODE`` environment variable wandb itself accepts.
_WANDB_ENV_MODES = {"offline": "offline", "dryrun": "offline", "online": "online", "run": "online", "disabled": "disabled"}


def _as_number(value: Any) -> Any:
    if isinstance(value, Tensor):
        return value.item()
    return value


def _read_rows(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    """Header and rows of a metrics file; a row cut short by a killed process is dropped."""
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        header = list(reader.fieldnames or [])
        rows = []
        for row in reader:
            if None in row or any(value is None for value in row.values()):
                continue  # a truncated last line
            rows.append(row)
    return header, rows


def _step_of(row: Mapping[str, str]) -> int | None:
    try:
        return int(float(row.get("step", "")))
    except ValueError:
        return None


def _write_rows_atomically(path: Path, header: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> None:
    with atomic_open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(header))
        writer.writeheader()
        writer.writerows(rows)


class StepRowWriter(ExperimentWriter):
    """Lightning's CSV experiment writer with one row per step, appended as steps complete.

    The metrics of one step (training loss, validation loss, …) arrive in several calls; they
    are merged into the step's row, which is appended to ``metrics.csv`` when the first metric
    of a later step arrives (or when the logger is saved at the end). A new column rewrites
    the file atomically with the wider header.

    Args:
        log_dir: the run directory.
        keep_before_step: resuming: keep the existing rows with ``step < keep_before_step``
            and continue after them (the rest is re-logged by the resumed run). ``None``: a
            fresh run; an existing, non-empty ``metrics.csv`` is an error (runs never
            overwrite each other's files).
    """

    def __init__(self, log_dir: str, keep_before_step: int | None = None) -> None:
        # ExperimentWriter.__init__ deletes an existing metrics file; set the state ourselves.
        self.hparams: dict[str, Any] = {}
        self.metrics: list[dict[str, Any]] = []
        self.metrics_keys: list[str] = []
        self._fs = get_filesystem(log_dir)
        self.log_dir = log_dir
        self.metrics_file_path = os.path.join(log_dir, self.NAME_METRICS_FILE)
        self._pending: dict[str, Any] | None = None
        os.makedirs(log_dir, exist_ok=True)
        path = Path(self.metrics_file_path)
        if path.is_file() and path.stat().st_size > 0:
            if keep_before_step is None:
                raise FileExistsError(
                    f"{path} already exists and this is not a resume; refusing to overwrite another run's metrics"
                )
            self._continue_from(path, keep_before_step)

    def _continue_from(self, path: Path, keep_before_step: int) -> None:
        header, rows = _read_rows(path)
        kept = [row for row in rows if (step := _step_of(row)) is not None and step < keep_before_step]
        if len(kept) != len(rows):
            backup = path.with_name(f"metrics-before-resume-{keep_before_step}.csv")
            version = 1
            while backup.exists():
                version += 1
                backup = path.with_name(f"metrics-before-resume-{keep_before_step}-{version}.csv")
            os.replace(path, backup)
            _write_rows_atomically(path, header, kept)
        self.metrics_keys = header

    def log_metrics(self, metrics_dict: dict[str, float], step: int | None = None) -> None:
        """Merge ``metrics_dict`` into the row of ``step``; a new step completes the previous row."""
        values = {key: _as_number(value) for key, value in metrics_dict.items()}
        if step is None:
            step = 0 if self._pending is None else int(self._pending["step"]) + 1
        if self._pending is not None and self._pending["step"] == step:
            self._pending.update(values)
            return
        if self._pending is not None:
            self.metrics.append(self._pending)
        self._pending = {**values, "step": step}

    def save(self, include_pending: bool = False) -> None:
        """Append the completed rows (and the current one with ``include_pending``)."""
        if include_pending and self._pending is not None:
            self.metrics.append(self._pending)
            self._pending = None
        super().save()

    def _rewrite_with_new_header(self, fieldnames: list[str]) -> None:
        header, rows = _read_rows(Path(self.metrics_file_path))
        _write_rows_atomically(Path(self.metrics_file_path), fieldnames, rows)


class RunCSVLogger(CSVLogger):
    """``metrics.csv`` directly in the run directory (no ``name/version_N`` sub-folders).

    Args:
        run_dir: the run directory.
        keep_before_step: see :class:`StepRowWriter` (the resumed checkpoint's global step).
    """

    def __init__(self, run_dir: str | os.PathLike, keep_before_step: int | None = None) -> None:
        super().__init__(save_dir=os.fspath(run_dir), name="", version="", flush_logs_every_n_steps=1)
        self._run_dir = os.fspath(run_dir)
        self._keep_before_step = keep_before_step

    @property
    def root_dir(self) -> str:
        return self._run_dir

    @property
    def log_dir(self) -> str:
        return self._run_dir

    @property
    @rank_zero_experiment
    def experiment(self) -> StepRowWriter:
        if self._experiment is None:
            self._experiment = StepRowWriter(self._run_dir, self._keep_before_step)
        return self._experiment

    @rank_zero_only
    def log_metrics(self, metrics: dict[str, Tensor | float], step: int | None = None) -> None:
        self.experiment.log_metrics(metrics, step)
        self.experiment.save()

    @rank_zero_only
    def finalize(self, status: str) -> None:
        if self._experiment is not None:
            self._experiment.save(include_pending=True)


def resolve_wandb_mode(option: str | None = None) -> str:
    """The wandb mode: the ``--wandb_mode`` option, else ``WANDB_MODE``, else ``"offline"``.

    Online logging happens only when one of the two asks for it.
    """
    if option is not None:
        if option not in WANDB_MODES:
            raise ValueError(f"unknown wandb mode {option!r}; valid modes: {', '.join(WANDB_MODES)}")
        return option
    environment = os.environ.get("WANDB_MODE")
    if environment is None or environment.strip() == "":
        return "offline"
    mode = _WANDB_ENV_MODES.get(environment.strip().lower())
    if mode is None:
        raise ValueError(
            f"unknown WANDB_MODE={environment!r} in the environment; valid modes: {', '.join(WANDB_MODES)}"
        )
    return mode


def create_wandb_logger(
    run_dir: str | os.PathLike,
    *,
    name: str,
    group: str,
    job_type: str,
    tags: Sequence[str],
    mode: str,
    project: str = "lemurs",
    run_id: str | None = None,
) -> WandbLogger:
    """A :class:`WandbLogger` whose files go to ``run_dir/wandb``.

    ``run_id`` reuses the id of an earlier run (a resumed training run keeps its wandb id).
    The run starts lazily, on the first log; :func:`finish_wandb` ends it.
    """
    import wandb

    Path(run_dir).mkdir(parents=True, exist_ok=True)
    logger = WandbLogger(
        name=name,
        save_dir=os.fspath(run_dir),
        project=project,
        id=run_id,
        group=group,
        job_type=job_type,
        tags=list(tags),
        mode=mode,
        settings=wandb.Settings(console="off", silent=True, disable_git=True, save_code=False),
    )
    if logger._wandb_init.get("anonymous") is None:
        logger._wandb_init.pop("anonymous", None)  # wandb warns about the unused setting otherwise
    return logger


def finish_wandb(loggers: Sequence[Any], exit_code: int = 0) -> None:
    """End the wandb run of ``loggers`` (and any run left open in this process).

    wandb reuses one run per process otherwise: the next ``WandbLogger`` would log into it.
    """
    import wandb

    for logger in loggers:
        if isinstance(logger, WandbLogger) and getattr(logger, "_experiment", None) is not None:
            try:
                logger._experiment.finish(exit_code=exit_code)
            finally:
                logger._experiment = None
    if wandb.run is not None:
        wandb.finish(exit_code=exit_code)


def wandb_run_id(logger: WandbLogger) -> str | None:
    """The id of the logger's run if it started (``None`` otherwise or when disabled)."""
    experiment = getattr(logger, "_experiment", None)
    run_id = getattr(experiment, "id", None)
    return run_id if isinstance(run_id, str) and run_id else None
