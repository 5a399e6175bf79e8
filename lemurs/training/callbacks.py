"""The callbacks of every run: what it records besides Lightning's state, and its config."""

from __future__ import annotations

import math
import time
from typing import Any, Mapping

import lightning.pytorch as pl
import yaml
from lightning.pytorch.callbacks import Callback, ModelCheckpoint
from lightning.pytorch.cli import SaveConfigCallback
from lightning.pytorch.loggers import WandbLogger

from lemurs import stopping
from lemurs.training.errors import TrainingDiverged
from lemurs.training.loggers import wandb_run_id
from lemurs.training.module import LemursModule

__all__ = ["CHECKPOINT_RUN_KEY", "RunConfigCallback", "RunRecorder"]

#: Key of the run metadata lemurs adds to every checkpoint.
CHECKPOINT_RUN_KEY = "lemurs_run"


def _validation_batches(trainer: pl.Trainer, loader: Any) -> int | None:
    limit = trainer.limit_val_batches
    if isinstance(limit, int):
        return limit
    if isinstance(limit, float) and limit < 1.0:
        try:
            return int(len(loader) * limit)
        except TypeError:
            return None
    return None


class RunRecorder(Callback):
    """What a run records besides Lightning's own state.

    * the untrained policy's validation loss (on the same windows and batch limit as
      ``val_loss``), logged as ``untrained_val_loss`` at step 0 before the first update;
    * a final validation and a final ``last.ckpt`` at ``max_steps`` (the best checkpoint then
      sees the last weights as well);
    * the accumulated wall time and the wandb run id (kept across a resume through the
      callback's checkpoint state), and ``checkpoint["lemurs_run"]`` — the run's metadata
      (data config, seeds, run directory) for ``lemurs validate`` / ``test``;
    * a stop asked for (SIGTERM, Ctrl-C: :mod:`lemurs.stopping`) during a training step whose
      predecessor took less than :data:`~lemurs.stopping.STEP_GRACE_S` lets the step finish,
      saves ``last.ckpt`` at it and stops there; anywhere else the stop is immediate and
      ``last.ckpt`` stays at its last save.
    """

    def __init__(self, metadata: Mapping[str, Any] | None = None, last_checkpoint: str | None = None) -> None:
        self.metadata = dict(metadata or {})
        self.last_checkpoint = last_checkpoint
        self.untrained_val_loss: float | None = None
        self.previous_wall_time = 0.0
        self.wandb_id: str | None = None
        self._started: float | None = None
        self._step_began: float | None = None
        self._step_seconds: float | None = None  # the last training step of this process
        self._holding = False

    # -- persisted state -------------------------------------------------------------
    def wall_time(self) -> float:
        current = 0.0 if self._started is None else time.perf_counter() - self._started
        return self.previous_wall_time + current

    def state_dict(self) -> dict[str, Any]:
        return {"untrained_val_loss": self.untrained_val_loss, "wall_time_s": self.wall_time(), "wandb_id": self.wandb_id}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.untrained_val_loss = state_dict.get("untrained_val_loss")
        self.previous_wall_time = float(state_dict.get("wall_time_s") or 0.0)
        self.wandb_id = state_dict.get("wandb_id") or self.wandb_id

    def on_save_checkpoint(self, trainer: pl.Trainer, pl_module: pl.LightningModule, checkpoint: dict[str, Any]) -> None:
        checkpoint[CHECKPOINT_RUN_KEY] = dict(self.metadata)

    # -- hooks ------------------------------------------------------------------------
    def on_fit_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._started = time.perf_counter()
        for logger in trainer.loggers:
            run_id = wandb_run_id(logger) if isinstance(logger, WandbLogger) else None
            if run_id:
                self.wandb_id = run_id

    def on_train_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if self.untrained_val_loss is not None or trainer.global_step != 0:
            return
        datamodule = trainer.datamodule
        if datamodule is None or not isinstance(pl_module, LemursModule) or trainer.limit_val_batches == 0:
            return
        loader = datamodule.val_dataloader()
        value = pl_module.evaluate_loader(loader, _validation_batches(trainer, loader))
        if value is None:
            return
        self.untrained_val_loss = value
        if not math.isfinite(value):
            raise TrainingDiverged(0, f"non-finite validation loss of the untrained policy ({value})")
        for logger in trainer.loggers:
            logger.log_metrics({"untrained_val_loss": value}, step=0)

    def on_train_batch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule, batch: Any, batch_idx: int) -> None:
        self._step_began = time.perf_counter()
        if stopping.active() and self._step_seconds is not None and self._step_seconds < stopping.STEP_GRACE_S:
            stopping.hold()  # a short step finishes and is saved before the stop
            self._holding = True

    def on_train_batch_end(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        if self._step_began is not None:
            self._step_seconds = time.perf_counter() - self._step_began
        if self._holding:
            self._holding = False
            if stopping.release() and self.last_checkpoint is not None:
                trainer.save_checkpoint(self.last_checkpoint, weights_only=False)
            stopping.raise_if_pending()
        if trainer.max_steps is not None and 0 < trainer.max_steps <= trainer.global_step:
            trainer.should_stop = True  # validate once more at the last step

    def on_exception(self, trainer: pl.Trainer, pl_module: pl.LightningModule, exception: BaseException) -> None:
        if self._holding:
            self._holding = False
            stopping.release()

    def on_train_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if self.last_checkpoint is None:
            return
        saved = [
            getattr(callback, "_last_global_step_saved", None)
            for callback in trainer.checkpoint_callbacks
            if isinstance(callback, ModelCheckpoint) and callback.save_last
        ]
        if trainer.global_step not in saved:
            trainer.save_checkpoint(self.last_checkpoint, weights_only=False)



class RunConfigCallback(SaveConfigCallback):
    """Lightning's config saver, writing the run's config and logging it to wandb."""

    def __init__(self, *args: Any, wandb_config: Mapping[str, Any] | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.wandb_config = dict(wandb_config or {})

    def save_config(self, trainer: pl.Trainer, pl_module: pl.LightningModule, stage: str) -> None:
        config = dict(self.wandb_config)
        config["config"] = yaml.safe_load(self.parser.dump(self.config, skip_none=False))
        if isinstance(pl_module, LemursModule):
            config["parameters"] = pl_module.policy.num_parameters()
        for logger in trainer.loggers:
            if isinstance(logger, WandbLogger):
                logger.log_hyperparams(config)

