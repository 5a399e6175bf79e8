"""Training with Lightning: the LightningModule, the run directory and the ``lemurs fit`` CLI.

* :class:`LemursModule` — a :class:`~lemurs.head.PortHamiltonianPolicy` (``self.policy``)
  trained on demonstration windows with the loss of spec §4 (:func:`window_loss`), Adam,
  validation on the data module's fixed, seeded evaluation windows (``val_loss``,
  ``val_loss_per_robot``), and a :class:`TrainingDiverged` error at the first non-finite
  loss, state or gradient.
* :class:`LemursCLI` — LightningCLI over :class:`LemursModule` and
  :class:`lemurs.data.DemonstrationDataModule` (typed from their signatures, stacked
  ``--config`` files, dotted overrides, ``--print_config``). ``data.task``, ``data.robots``,
  ``data.variant`` and ``data.step`` are linked into the model, so they are set once.
  Backbone and task names are checked against the registries, and the policy is built once
  as a dry run, before any data is generated.
* :func:`fit`, :func:`run` and :func:`cli_main` — the Python and command-line entry points.

The run directory (shared with ``lemurs sweep``, ``lemurs compare`` and ``lemurs evaluate``)
is ``run_root/run_name`` (``--run_root``, default ``runs``; ``--run_name``, default
``{task}-{backbone}-s{seed}``); an existing directory gets a suffix ``-2``, ``-3``, … unless
the run resumes it (``--ckpt_path last`` or a checkpoint inside it). It holds::

    config.yaml                 the full resolved config (a resume writes config-resume-N.yaml)
    metrics.csv                 one row per logged step: step, train_loss, val_loss, ...
    checkpoints/last.ckpt       every ``--checkpoint_every`` steps and at the end
    checkpoints/best.ckpt       lowest val_loss
    wandb/                      the wandb run (offline unless asked otherwise)
    summary.json                written when fit ends, status "completed" or "failed"

A checkpoint alone rebuilds the policy: ``lemurs.checkpoints.load_policy(path)`` (the module
stores ``policy_config`` in its hyper-parameters and keeps the policy at ``self.policy``).

Rows of ``metrics.csv`` are indexed by Lightning's logging step: the row of step ``s`` holds
the training loss of the batch before update ``s + 1`` and, on validation steps, ``val_loss``
after that update; ``untrained_val_loss`` (the validation loss before any update, on the same
windows) sits in row 0. A resume keeps the rows before the checkpoint's step and re-logs the
rest, so the step column stays continuous (the file as it was is kept beside it).

A resume never loses what the run recorded (:mod:`lemurs.resume`): a run whose last checkpoint
is already at ``max_steps`` is left exactly as it is (``lemurs fit`` says so and exits 0; raise
``--trainer.max_steps`` to train further), a resumed summary keeps the lowest ``best_val_loss``,
and ``--ckpt_path last`` with a ``--run_name`` that does not exist is an error naming the runs
that do.

``lemurs validate`` / ``lemurs test --ckpt_path CKPT`` (a file, or ``last`` / ``best`` with
``--run_name``) evaluate a checkpoint on the same evaluation windows; the checkpoint's model and
task win over the config (as in LightningCLI), and its training run's data options fill in the
ones left at their defaults. They write a directory of their own, ``{run}-validate`` /
``{run}-test`` (``-2``, … if taken), with ``config.yaml``, ``metrics.csv``, ``wandb/`` (job
type ``eval``) and ``results.json``.

Multi-process training (``--trainer.strategy ddp --trainer.devices N``) shares one run
directory: the launching process hands it to the workers it starts (``LEMURS_RUN``); only
rank 0 writes logs, checkpoints and the summary.
"""

from __future__ import annotations

import inspect
import json
import math
import os
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Mapping, Optional, Sequence

import lightning.pytorch as pl
import torch
import yaml
from jsonargparse import ArgumentError, Namespace
from jsonargparse.typing import PositiveFloat, PositiveInt
from lightning.pytorch.callbacks import Callback, ModelCheckpoint
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI, SaveConfigCallback
from lightning.pytorch.loggers import Logger, WandbLogger
from lightning.pytorch.utilities.rank_zero import rank_zero_only
from torch import Tensor

from lemurs.backbones import BACKBONES
from lemurs.closed_loop import ExpertRelabelling, closed_loop_distance
from lemurs.files import atomic_write_text
from lemurs.fit_help import LemursArgumentParser, explain_parse_error, parser_options
from lemurs.resume import RunAlreadyFinished, existing_runs, keep_recorded, refuse_finished_run
from lemurs.head import PortHamiltonianPolicy, create_policy
from lemurs.compiled import check_training_loss
from lemurs.losses import LOSSES, window_loss
from lemurs.metrics import finite_or_none
from lemurs.loggers import (
    RunCSVLogger,
    create_wandb_logger,
    finish_wandb,
    resolve_wandb_mode,
    wandb_run_id,
)
from lemurs.registry import UnknownNameError
from lemurs.tasks import TASKS

__all__ = [
    "ConfigError",
    "RunAlreadyFinished",
    "LemursCLI",
    "LemursModule",
    "RunRecorder",
    "TrainingDiverged",
    "cli_main",
    "fit",
    "run",
    "window_loss",
]

#: Keys of the data module that are linked into the model (set once, under ``data.``).
LINKED_DATA_KEYS = ("task", "robots", "variant", "step")
#: Seed of the closed-loop validation starts (``lemurs evaluate`` uses seed 0 by default, so
#: the checkpoint is never chosen on the starts it is reported on).
CLOSED_LOOP_SEED = 7919
#: ``--best_by``: the metric that chooses ``best.ckpt``.
BEST_BY = {"closed_loop": "val_final_distance", "val_loss": "val_loss"}
CHECKPOINT_DIR = "checkpoints"
LAST_CHECKPOINT = "last"
BEST_CHECKPOINT = "best"
SUMMARY_FILE = "summary.json"
RESULTS_FILE = "results.json"
#: Environment variable through which a DDP launcher process hands its run to its workers.
RUN_ENVIRONMENT = "LEMURS_RUN"
#: Key of the run metadata lemurs adds to every checkpoint.
CHECKPOINT_RUN_KEY = "lemurs_run"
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


class TrainingDiverged(RuntimeError):
    """A non-finite loss, state or gradient stopped training.

    Attributes:
        step: the global step (optimizer steps taken) at which it happened.
        what: what was not finite.
    """

    def __init__(self, step: int, what: str) -> None:
        self.step = step
        self.what = what
        super().__init__(f"training diverged at step {step}: {what}")


class ConfigError(ValueError):
    """A configuration rejected before any data generation or training starts."""


# ---------------------------------------------------------------------------------------
# The loss (spec §4)
# ---------------------------------------------------------------------------------------


# ---------------------------------------------------------------------------------------
# The LightningModule
# ---------------------------------------------------------------------------------------


class LemursModule(pl.LightningModule):
    """A port-Hamiltonian policy trained on demonstration windows (spec §4).

    Args:
        backbone: registered backbone name (``lemurs list``).
        backbone_options: extra keyword arguments of the backbone.
        structure: ``"matched"`` (the executed closed loop is port-Hamiltonian, spec §3.1) or
            ``"paper"`` (the paper's head, spec §3).
        anchor: matched only: ``"deviation"``, ``"goal_offset"`` or ``"none"`` (how the
            potential is anchored at the goal layout, :class:`~lemurs.head.PortHamiltonianPolicy`).
        token_scale: squash the backbones' input tokens to at most this length (``None``: off).
        energy_context: ``"neighbourhood"`` or ``"pairwise"``: what the H backbone sees per slot
            (pairwise keeps H continuous as a time-varying graph's edges change).
        damping_floor: matched only, a constant added to every robot's own velocity damping.
        own_gains: matched only, every robot's own learned spring to its goal and damping
            (two scalars shared by all robots, :class:`~lemurs.head.PortHamiltonianPolicy`).
        compile: roll out with the compiled head (:mod:`lemurs.compiled`); the first training
            batch checks the loss and parameter gradients against eager (eager, with a
            warning, where they differ). Off by default: a cold compile costs about a minute.
        j_form: ``"gyrator"`` or ``"general"``; ``None`` takes the backbone's default.
        hops: ``k`` of the k-hop neighbourhoods.
        dynamics: ``"robots"`` (``ṗ = v, v̇ = u``) or ``"desired"`` (``ẋ = (J − R)∇H``).
        solver: torchdiffeq method of the rollout (``"euler"`` in the paper).
        adjoint: gradients by the adjoint method instead of through the solver.
        lr: Adam's learning rate (paper: 1e-3).
        loss: registered loss (:mod:`lemurs.losses`): ``window`` (the paper's) or ``goal_relative``.
        closed_loop_robots: team sizes of the closed-loop validation: at every validation the
            policy runs ``closed_loop_trials`` seeded 10 s rollouts under what the robots
            execute at each size, logged as ``val_final_distance_n{n}`` and, averaged over the
            sizes, ``val_final_distance`` (the best checkpoint's metric with
            ``--best_by closed_loop``). ``None``: the training size; ``[]``: off.
        closed_loop_trials: rollouts per size of that validation.
        relabel_every: every this many steps, roll the policy out and label windows from the
            states it visits with the expert (:class:`~lemurs.closed_loop.ExpertRelabelling`);
            0 (default) off. Each step then also fits ``relabel_batch`` of those windows per size.
        relabel_robots: team sizes to relabel at (``None``: the training size).
        relabel_batch: relabelled windows per size in every training batch.
        window_curriculum: window lengths (samples) used in turn over equal parts of
            ``max_steps``, each at most ``data.window`` (the data's windows are cut to the
            current length); ``None``: always ``data.window``.
        task, robots, variant, step: the task (linked from ``data.*`` by the CLI).

    The policy is ``self.policy``; ``self.hparams["policy_config"]`` holds the keyword
    arguments of :func:`lemurs.create_policy` that rebuild it, so a checkpoint alone is
    enough for :func:`lemurs.checkpoints.load_policy`.

    Logged: ``train_loss`` every step; ``val_loss`` and ``val_loss_per_robot`` (the loss
    divided by n, spec §4's normalisation) averaged over the validation windows; ``test_loss``
    and ``test_loss_per_robot`` likewise. A non-finite loss, rollout state or gradient raises
    :class:`TrainingDiverged` naming the step (on every process at once under DDP).

    Shapes:
        batch: ``{"trajectory": [window, batch, robots, 4], "goal": [batch, robots, 4]}``
    """

    def __init__(
        self,
        backbone: str = "self_attention",
        backbone_options: Optional[dict[str, Any]] = None,
        structure: Literal["matched", "paper"] = "matched",
        anchor: Optional[Literal["deviation", "goal_offset", "none"]] = None,
        token_scale: Optional[PositiveFloat] = None,
        energy_context: Literal["neighbourhood", "pairwise"] = "neighbourhood",
        damping_floor: float = 0.0,
        own_gains: bool = False,
        compile: bool = False,
        j_form: Optional[Literal["gyrator", "general"]] = None,
        hops: PositiveInt = 1,
        dynamics: Literal["robots", "desired"] = "robots",
        solver: Literal["euler", "midpoint", "rk4", "dopri5"] = "euler",
        adjoint: bool = False,
        lr: PositiveFloat = 1e-3,
        loss: str = "window",
        closed_loop_robots: Optional[list[PositiveInt]] = None,
        closed_loop_trials: PositiveInt = 10,
        relabel_every: int = 0,
        relabel_robots: Optional[list[PositiveInt]] = None,
        relabel_batch: PositiveInt = 50,
        window_curriculum: Optional[list[PositiveInt]] = None,
        task: str = "fixed_swapping",
        robots: PositiveInt = 4,
        variant: Optional[str] = None,
        step: Optional[PositiveFloat] = None,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        task_options = {} if step is None else {"step": float(step)}
        self.policy = create_policy(
            backbone,
            task,
            robots=int(robots),
            variant=variant,
            task_options=task_options,
            backbone_options=dict(backbone_options or {}),
            structure=structure,
            anchor=anchor,
            token_scale=token_scale,
            energy_context=energy_context,
            damping_floor=damping_floor,
            own_gains=own_gains,
            compile=compile,
            j_form=j_form,
            hops=int(hops),
            dynamics=dynamics,
            solver=solver,
            adjoint=adjoint,
        )
        self.hparams["policy_config"] = self.policy.config
        self.lr = float(lr)
        self.loss_name = LOSSES.resolve(loss)
        self.loss_function = LOSSES.get(self.loss_name)
        self.closed_loop_robots = [int(robots)] if closed_loop_robots is None else [int(n) for n in closed_loop_robots]
        self.closed_loop_trials = int(closed_loop_trials)
        if relabel_every < 0:
            raise ValueError(f"relabel_every must be ≥ 0 (0: off), got {relabel_every}")
        self.relabel_every = int(relabel_every)
        self.relabel_batch = int(relabel_batch)
        self.relabelling: ExpertRelabelling | None = None
        self.best_val_loss: float | None = None  # the lowest val_loss seen in fit (summary.json)
        self._relabel_robots = [int(robots)] if relabel_robots is None else [int(n) for n in relabel_robots]
        self.window_curriculum = [int(w) for w in window_curriculum] if window_curriculum else None
        if self.window_curriculum is not None and min(self.window_curriculum) < 2:
            raise ValueError(f"window_curriculum lengths must be ≥ 2 samples, got {self.window_curriculum}")
        for size in set(self.closed_loop_robots) | set(self._relabel_robots):
            if not self.policy.any_team_size and size != int(robots):
                raise ValueError(
                    f"backbone {self.policy.backbone_name!r} runs at its training team size {robots} only; "
                    f"closed_loop_robots / relabel_robots cannot include {size}"
                )

    # -- the loss ----------------------------------------------------------------------
    def current_window(self) -> int | None:
        """The window length of the curriculum at this step (``None``: the data's)."""
        if self.window_curriculum is None or self._trainer is None:
            return None
        max_steps = max(int(self.trainer.max_steps or 0), 1)
        stage = min(len(self.window_curriculum) - 1, self.global_step * len(self.window_curriculum) // max_steps)
        return self.window_curriculum[stage]

    def compute_loss(self, batch: Mapping[str, Tensor], training: bool = False) -> tuple[Tensor, Tensor]:
        """The loss of a batch dict: ``model.loss`` in training, :func:`window_loss` otherwise
        (so ``val_loss`` compares runs whatever loss they trained with).

        In training, batches of other team sizes (``batch["extra"]``, ``data.mixed_robots``)
        and relabelled windows add their losses weighted by ``n / n_b`` (per robot, scaled to
        the training size), averaged over the parts; the curriculum cuts the windows.

        Shapes:
            returns the loss ``[]`` and the rollout ``[window, batch, robots, 4]`` (training size)
        """
        if not training:
            return window_loss(self.policy, batch["trajectory"], batch["goal"])
        window = self.current_window()
        loss, prediction = self.loss_function(self.policy, batch["trajectory"][:window], batch["goal"])
        robots = int(batch["goal"].shape[1])
        parts = [loss]
        extra = list(batch.get("extra") or [])
        if self.relabelling is not None:
            extra += [b for n in self.relabelling.robots if (b := self.relabelling.batch(n, self.relabel_batch)) is not None]
        for other in extra:
            other_loss, other_prediction = self.loss_function(self.policy, other["trajectory"][:window], other["goal"])
            self._check_finite(other_loss, other_prediction, "training")
            parts.append(other_loss * robots / int(other["goal"].shape[1]))
        return torch.stack(parts).mean(), prediction

    @staticmethod
    def batch_size_of(batch: Mapping[str, Tensor]) -> int:
        return int(batch["goal"].shape[0])

    def _all_ranks(self, flag: bool) -> bool:
        """True only if ``flag`` holds on every process (so all ranks stop together)."""
        trainer = self._trainer
        if trainer is None or trainer.world_size <= 1:
            return flag
        return bool(trainer.strategy.reduce_boolean_decision(flag, all=True))

    def _check_finite(self, loss: Tensor, prediction: Tensor, stage: str) -> None:
        loss_finite = bool(torch.isfinite(loss).item())
        state_finite = bool(torch.isfinite(prediction).all().item())
        if self._all_ranks(loss_finite and state_finite):
            return
        if not state_finite:
            what = f"non-finite state in the {stage} rollout"
        elif not loss_finite:
            what = f"non-finite {stage} loss ({loss.item()})"
        else:
            what = f"non-finite {stage} loss or state on another process"
        raise TrainingDiverged(self.global_step, what)

    # -- Lightning hooks ---------------------------------------------------------------
    def on_train_batch_start(self, batch: Any, batch_idx: int) -> None:
        if self.relabel_every and self.global_step % self.relabel_every == 0 and self.global_step > 0:
            if self.relabelling is None:
                window = int(batch["trajectory"].shape[0])
                self.relabelling = ExpertRelabelling(
                    self._relabel_robots, trials=20, windows=self.relabel_batch * 2, window=window,
                    capacity=self.relabel_batch * 10, seed=int(torch.initial_seed()) % (2**31),
                )
            self.relabelling.refresh(self.policy)

    def training_step(self, batch: Mapping[str, Tensor], batch_idx: int) -> Tensor:
        if self.policy.compile_enabled:  # once: the compiled loss and gradients against eager
            check_training_loss(self.policy, lambda: self.loss_function(self.policy, batch["trajectory"], batch["goal"])[0])
        loss, prediction = self.compute_loss(batch, training=True)
        self._check_finite(loss, prediction, "training")
        self.log("train_loss", loss, on_step=True, on_epoch=False, prog_bar=True, batch_size=self.batch_size_of(batch))
        return loss

    def on_before_optimizer_step(self, optimizer: torch.optim.Optimizer) -> None:
        finite = all(
            bool(torch.isfinite(parameter.grad).all()) for parameter in self.parameters() if parameter.grad is not None
        )
        if not self._all_ranks(finite):
            raise TrainingDiverged(self.global_step, "non-finite gradient")

    def _evaluation_step(self, batch: Mapping[str, Tensor], prefix: str) -> Tensor:
        loss, prediction = self.compute_loss(batch)
        if self.trainer.state.fn == "fit":
            self._check_finite(loss, prediction, "validation")
        size = self.batch_size_of(batch)
        robots = int(batch["goal"].shape[1])
        self.log(f"{prefix}_loss", loss, on_step=False, on_epoch=True, prog_bar=True, batch_size=size, sync_dist=True)
        self.log(f"{prefix}_loss_per_robot", loss / robots, on_step=False, on_epoch=True, batch_size=size, sync_dist=True)
        return loss

    def validation_step(self, batch: Mapping[str, Tensor], batch_idx: int) -> Tensor:
        return self._evaluation_step(batch, "val")

    def on_validation_epoch_end(self) -> None:
        """The closed-loop validation (``closed_loop_robots``): final distance after 10 s."""
        loss = self.trainer.callback_metrics.get("val_loss")
        if self.trainer.state.fn == "fit" and loss is not None and math.isfinite(float(loss)):
            self.best_val_loss = min(self.best_val_loss, float(loss)) if self.best_val_loss is not None else float(loss)
        if not self.closed_loop_robots:
            return
        means = []
        for robots in self.closed_loop_robots:
            distance = closed_loop_distance(self.policy, robots, self.closed_loop_trials, seed=CLOSED_LOOP_SEED).mean()
            self.log(f"val_final_distance_n{robots}", distance, on_step=False, on_epoch=True, sync_dist=True)
            means.append(distance)
        self.log("val_final_distance", torch.stack(means).mean(), on_step=False, on_epoch=True, prog_bar=True, sync_dist=True)

    def test_step(self, batch: Mapping[str, Tensor], batch_idx: int) -> Tensor:
        return self._evaluation_step(batch, "test")

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint["lemurs_best_val_loss"] = self.best_val_loss

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        self.best_val_loss = checkpoint.get("lemurs_best_val_loss", self.best_val_loss)

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self.policy.parameters(), lr=self.lr)

    @torch.no_grad()
    def evaluate_loader(self, batches: Any, limit: int | None = None) -> float | None:
        """Mean :func:`window_loss` over the windows of ``batches`` (first ``limit`` batches).

        Weighted by batch size, i.e. the mean over windows, as the logged ``val_loss``.
        """
        total, count = 0.0, 0
        for index, batch in enumerate(batches):
            if limit is not None and index >= limit:
                break
            if self._trainer is not None:
                batch = self.trainer.strategy.batch_to_device(batch)
            loss, _ = self.compute_loss(batch)
            size = self.batch_size_of(batch)
            total += float(loss) * size
            count += size
        return total / count if count else None


def _module_keys() -> set[str]:
    return set(inspect.signature(LemursModule.__init__).parameters) - {"self"}


# ---------------------------------------------------------------------------------------
# Run bookkeeping
# ---------------------------------------------------------------------------------------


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
      (data config, seeds, run directory) for ``lemurs validate`` / ``test``.
    """

    def __init__(self, metadata: Mapping[str, Any] | None = None, last_checkpoint: str | None = None) -> None:
        self.metadata = dict(metadata or {})
        self.last_checkpoint = last_checkpoint
        self.untrained_val_loss: float | None = None
        self.previous_wall_time = 0.0
        self.wandb_id: str | None = None
        self._started: float | None = None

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

    def on_train_batch_end(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        if trainer.max_steps is not None and 0 < trainer.max_steps <= trainer.global_step:
            trainer.should_stop = True  # validate once more at the last step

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


# ---------------------------------------------------------------------------------------
# The run directory
# ---------------------------------------------------------------------------------------


@dataclass
class RunDirectory:
    """Where a run writes and what it resumes.

    Attributes:
        path: the run directory.
        checkpoint: the checkpoint to start from (``None``: fresh weights).
        resume_step: the global step training restarts at (0 for a fresh run); the rows of
            ``metrics.csv`` from this step on are replaced.
        resumed: whether the run continues an existing run directory.
        config_name: the file the resolved config is written to.
    """

    path: Path
    checkpoint: Path | None = None
    resume_step: int = 0
    resumed: bool = False
    config_name: str = "config.yaml"

    def to_environment(self) -> str:
        return json.dumps(
            {
                "pid": os.getpid(),
                "path": str(self.path),
                "checkpoint": None if self.checkpoint is None else str(self.checkpoint),
                "resume_step": self.resume_step,
                "resumed": self.resumed,
                "config_name": self.config_name,
            }
        )

    @classmethod
    def from_environment(cls) -> "RunDirectory | None":
        """The run handed down by the launching process (DDP workers), if this is one."""
        raw = os.environ.get(RUN_ENVIRONMENT)
        if not raw:
            return None
        try:
            data = json.loads(raw)
        except json.JSONDecodeError:
            return None
        if data.get("pid") != os.getppid():
            return None
        checkpoint = data.get("checkpoint")
        return cls(
            Path(data["path"]),
            None if checkpoint is None else Path(checkpoint),
            int(data.get("resume_step", 0)),
            bool(data.get("resumed", False)),
            data.get("config_name", "config.yaml"),
        )


def claim_run_directory(run_root: str | os.PathLike, run_name: str) -> Path:
    """Create and return ``run_root/run_name``, or ``…-2``, ``…-3``, … if it exists.

    ``mkdir`` is atomic, so concurrent runs never claim the same directory.
    """
    root = Path(run_root)
    root.mkdir(parents=True, exist_ok=True)
    candidate, suffix = root / run_name, 1
    while True:
        try:
            candidate.mkdir()
            return candidate
        except FileExistsError:
            suffix += 1
            candidate = root / f"{run_name}-{suffix}"


def _free_config_name(path: Path) -> str:
    if not (path / "config.yaml").exists():
        return "config.yaml"
    index = 1
    while (path / f"config-resume-{index}.yaml").exists():
        index += 1
    return f"config-resume-{index}.yaml"


def checkpoint_step(path: str | os.PathLike) -> int:
    """The global step stored in a Lightning checkpoint (a clear error for an unreadable file)."""
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:
        raise ConfigError(f"checkpoint {str(path)!r} could not be read ({type(error).__name__}: {error})") from None
    if not isinstance(checkpoint, dict):
        raise ConfigError(f"{str(path)!r} is not a Lightning checkpoint")
    return int(checkpoint.get("global_step", 0))


def _check_run_name(run_name: str) -> str:
    if not run_name or run_name in {".", ".."} or "/" in run_name or os.sep in run_name:
        raise ConfigError(f"run_name must be a plain directory name (no '/'), got {run_name!r}")
    return run_name


def resolve_fit_run(run_root: str | os.PathLike, run_name: str, ckpt_path: str | None) -> RunDirectory:
    """The run directory of ``lemurs fit`` (the contract in the module docstring).

    * ``ckpt_path="last"``: resume ``run_root/run_name`` from ``checkpoints/last.ckpt``; with
      no checkpoint there yet, start it over from step 0 in the same directory; a run that
      does not exist is a :class:`ConfigError` naming the runs of ``run_root``.
    * ``ckpt_path`` a file inside ``run_root/run_name``: resume that directory from it.
    * another file: a new directory, training continuing from that checkpoint's state.
    * ``None``: a new directory; an existing one gets a ``-2``, ``-3``, … suffix.
    """
    _check_run_name(run_name)
    base = Path(run_root) / run_name
    if ckpt_path == LAST_CHECKPOINT:
        last = base / CHECKPOINT_DIR / f"{LAST_CHECKPOINT}.ckpt"
        if last.is_file():
            return RunDirectory(base, last, checkpoint_step(last), True, _free_config_name(base))
        if base.is_dir():
            warnings.warn(f"--ckpt_path last: {last} does not exist; restarting {base} from step 0", stacklevel=2)
            return RunDirectory(base, None, 0, True, _free_config_name(base))
        raise ConfigError(
            f"--ckpt_path last: there is no run {run_name!r} in {str(run_root)!r} to resume; "
            f"{existing_runs(run_root, run_name, CHECKPOINT_DIR)} (leave out --ckpt_path to start a new run)"
        )
    if ckpt_path is not None:
        if ckpt_path in {"best", "hpc", "registry"}:
            raise ConfigError(f"lemurs fit: --ckpt_path {ckpt_path!r} is not supported; give 'last' or a checkpoint file")
        checkpoint = Path(ckpt_path).expanduser().resolve()
        if not checkpoint.is_file():
            raise ConfigError(f"--ckpt_path {ckpt_path!r}: no such checkpoint file; give 'last' or an existing .ckpt file")
        step = checkpoint_step(checkpoint)
        if base.is_dir() and base.resolve() in checkpoint.parents:
            return RunDirectory(base, checkpoint, step, True, _free_config_name(base))
        return RunDirectory(claim_run_directory(run_root, run_name), checkpoint, step, False)
    return RunDirectory(claim_run_directory(run_root, run_name))


def _run_directory_of(checkpoint: Path) -> Path | None:
    """The run directory a checkpoint lives in (``RUN/checkpoints/x.ckpt``), if any."""
    if checkpoint.parent.name == CHECKPOINT_DIR and (checkpoint.parent.parent / "config.yaml").is_file():
        return checkpoint.parent.parent
    return None


# ---------------------------------------------------------------------------------------
# The CLI
# ---------------------------------------------------------------------------------------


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


def _default_datamodule_class() -> type:
    from lemurs.data import DemonstrationDataModule

    return DemonstrationDataModule


class LemursCLI(LightningCLI):
    """LightningCLI for ``lemurs fit | validate | test`` (see the module docstring).

    Top-level options besides LightningCLI's: ``--run_root``, ``--run_name``,
    ``--wandb_mode offline|online|disabled`` (default: ``WANDB_MODE``, else offline),
    ``--wandb_project`` and ``--checkpoint_every`` (steps between ``last.ckpt`` saves).
    """

    def __init__(self, args: Any = None, datamodule_class: type | None = None) -> None:
        self.run_directory: RunDirectory | None = None
        self.summary: dict[str, Any] | None = None
        self.run_loggers: list[Logger] = []
        self.recorder: RunRecorder | None = None
        self._checkpoint_callbacks: dict[str, ModelCheckpoint] = {}
        self._exported_environment = False
        self._checkpoint_metadata: dict[str, Any] = {}
        no_exit = {"exit_on_error": False}
        super().__init__(
            model_class=LemursModule,
            datamodule_class=datamodule_class or _default_datamodule_class(),
            save_config_callback=RunConfigCallback,
            parser_class=LemursArgumentParser,
            trainer_defaults={"inference_mode": False},
            seed_everything_default=0,
            parser_kwargs={**no_exit, "fit": dict(no_exit), "validate": dict(no_exit), "test": dict(no_exit)},
            args=args,
            run=True,
            auto_configure_optimizers=False,
        )

    @staticmethod
    def subcommands() -> dict[str, set[str]]:
        commands = LightningCLI.subcommands()
        return {name: commands[name] for name in ("fit", "validate", "test")}

    # -- parser ------------------------------------------------------------------------
    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        for key in LINKED_DATA_KEYS:
            parser.link_arguments(f"data.{key}", f"model.{key}")
        parser.add_argument("--run_root", type=str, default="runs", help="directory that holds the run directories")
        parser.add_argument(
            "--run_name",
            type=Optional[str],
            default=None,
            help="run directory name (default {task}-{backbone}-s{seed}; -2, -3, ... added if it exists)",
        )
        parser.add_argument(
            "--wandb_mode",
            type=Optional[Literal["offline", "online", "disabled"]],
            default=None,
            help="wandb mode (default: the WANDB_MODE environment variable, else offline)",
        )
        parser.add_argument("--wandb_project", type=str, default="lemurs", help="wandb project name")
        parser.add_argument(
            "--checkpoint_every", type=PositiveInt, default=100, help="training steps between saves of last.ckpt"
        )
        parser.add_argument(
            "--best_by",
            type=Literal["closed_loop", "val_loss"],
            default="closed_loop",
            help="what chooses checkpoints/best.ckpt: closed_loop (val_final_distance, the final distance to the "
            "goals after 10 s under what the robots execute; needs model.closed_loop_robots) or val_loss",
        )
        for option, registry in (("--model.backbone", BACKBONES), ("--data.task", TASKS)):
            action = parser._option_string_actions.get(option)
            if action is not None:  # list the registered names in --help (checked before any work)
                action.help = f"{(action.help or '').strip()} Registered: {', '.join(registry.names())}.".strip()

    def _parse_ckpt_path(self) -> None:
        """Checkpoints are resolved against the run directory in :meth:`before_instantiate_classes`."""

    def _set_seed(self) -> None:
        """Seeding waits until the config is validated (no "Seed set" line before an error)."""
        config = self.config[self.subcommand]
        if config.get("seed_everything") is True:  # a random seed, chosen now: it names the run
            config.seed_everything = int(torch.randint(0, 2**31 - 1, (1,)).item())

    # -- before anything is built ----------------------------------------------------------
    def before_instantiate_classes(self) -> None:
        subcommand = self.subcommand
        config = self.config[subcommand]
        if getattr(self, "_check_only", False):
            self._validate(config)
            raise ArgumentsChecked()
        if subcommand == "fit":
            config = self._prepare_fit(config)
        else:
            config = self._prepare_evaluation(subcommand, config)
        self.config[subcommand] = config
        super()._set_seed()

    def _validate(self, config: Namespace) -> None:
        """Registry names, the Trainer's autograd and a dry run of the policy, before any data."""
        model, data = config.model, config.data
        try:
            model.backbone = BACKBONES.resolve(model.backbone)
            data.task = TASKS.resolve(data.task)
        except UnknownNameError as error:
            raise ConfigError(str(error)) from None
        model.task = data.task
        if config.trainer.get("inference_mode"):
            raise ConfigError(
                "trainer.inference_mode must be false: the port-Hamiltonian head needs autograd for ∇H "
                "during validation and test"
            )
        try:
            resolve_wandb_mode(config.get("wandb_mode"))
        except ValueError as error:
            raise ConfigError(str(error)) from None
        if config.trainer.get("enable_checkpointing") is False:
            raise ConfigError(
                "trainer.enable_checkpointing must not be false: every run keeps checkpoints/last.ckpt and "
                "best.ckpt (set --checkpoint_every to save last.ckpt less often)"
            )
        options = {key: model[key] for key in _module_keys() if key in model}
        try:
            with torch.random.fork_rng(devices=[]):
                module = LemursModule(**options)  # dry runs: nothing is generated, the seeded generator untouched
        except (ValueError, TypeError, UnknownNameError) as error:
            raise ConfigError(f"the model config cannot build a policy: {error}") from None
        if (config.get("best_by") or "closed_loop") == "closed_loop" and not module.closed_loop_robots:
            raise ConfigError(
                "--best_by closed_loop needs the closed-loop validation: set model.closed_loop_robots "
                "(e.g. [4, 12]) or choose --best_by val_loss"
            )
        mixed = data.get("mixed_robots") or []
        if mixed and not module.policy.any_team_size:
            raise ConfigError(
                f"data.mixed_robots {list(mixed)} needs a backbone that works at any team size; "
                f"{model.backbone!r} runs at n = {data.robots} only"
            )
        try:
            self.datamodule_class(**config.data.as_dict())
        except (ValueError, TypeError, UnknownNameError) as error:
            raise ConfigError(f"the data config is invalid: {error}") from None

    def instantiate_classes(self) -> None:
        """Build the data module, model and trainer; a run that cannot start leaves no empty directory."""
        try:
            super().instantiate_classes()
        except BaseException:
            run = self.run_directory
            if run is not None and not run.resumed and run.path.is_dir() and not any(run.path.iterdir()):
                run.path.rmdir()
            raise

    def _apply_checkpoint_config(self, config: Namespace, checkpoint: Path) -> Namespace:
        """The model (and its task) of a checkpoint win over the config, as in LightningCLI."""
        try:
            stored = torch.load(checkpoint, map_location="cpu", weights_only=True)
        except Exception as error:
            problem = f"{type(error).__name__}: {error}"
            raise ConfigError(f"checkpoint {str(checkpoint)!r} could not be read ({problem})") from None
        hparams = dict(stored.get("hyper_parameters") or {})
        self._checkpoint_metadata = dict(stored.get(CHECKPOINT_RUN_KEY) or {})
        if "policy_config" not in hparams:
            raise ConfigError(f"{str(checkpoint)!r} is not a lemurs training checkpoint (no policy_config)")
        keys = _module_keys()
        model = {k: v for k, v in hparams.items() if k in keys and k not in LINKED_DATA_KEYS}
        data = {k: hparams[k] for k in LINKED_DATA_KEYS if k in hparams}
        stored_data = self._checkpoint_metadata.get("data") or {}
        if self.subcommand != "fit":
            defaults = self._parser(self.subcommand).get_defaults().get("data")
            for key, value in stored_data.items():
                if key in config.data and key not in data and config.data[key] == defaults.get(key):
                    data[key] = value  # the training run's evaluation data unless set here
        try:
            parsed = self._parser(self.subcommand).parse_object({"model": model, "data": data}, config)
        except ArgumentError as error:
            raise ConfigError(f"the config stored in {str(checkpoint)!r} does not fit this version: {error}") from None
        return parsed

    def _prepare_fit(self, config: Namespace) -> Namespace:
        inherited = RunDirectory.from_environment()
        ckpt = config.get("ckpt_path")
        applied: Path | None = None
        if inherited is None and ckpt not in (None, LAST_CHECKPOINT):
            path = Path(ckpt).expanduser()
            if path.is_file():
                applied = path.resolve()
                config = self._apply_checkpoint_config(config, applied)
        self._validate(config)
        seed = config.get("seed_everything")
        run_name = config.run_name or f"{config.data.task}-{config.model.backbone}-s{seed}"
        if inherited is not None:
            run = inherited
        elif rank_zero_only.rank != 0:  # a worker started on its own (torchrun, SLURM): no claiming
            base = Path(config.run_root) / _check_run_name(run_name)
            last = base / CHECKPOINT_DIR / f"{LAST_CHECKPOINT}.ckpt"
            if ckpt == LAST_CHECKPOINT:
                run = RunDirectory(base, last if last.is_file() else None, 0, True)
            else:
                run = RunDirectory(base, None if ckpt is None else Path(ckpt).expanduser().resolve())
        else:
            run = resolve_fit_run(config.run_root, run_name, ckpt)
            refuse_finished_run(run, config.trainer.get("max_steps"), SUMMARY_FILE)
        if run.checkpoint is not None and run.checkpoint != applied:
            config = self._apply_checkpoint_config(config, run.checkpoint)
            self._validate(config)
        self.run_directory = run
        config.run_name = run.path.name
        config.run_root = str(run.path.parent)
        config.ckpt_path = None if run.checkpoint is None else str(run.checkpoint)
        if run.checkpoint is not None and config.get("weights_only") is None:
            config.weights_only = True  # lemurs checkpoints hold tensors and plain data only
        self.save_config_kwargs = {"config_filename": run.config_name, "overwrite": False}
        self._export_run(run, inherited)
        return config

    def _export_run(self, run: RunDirectory, inherited: RunDirectory | None) -> None:
        """Hand the run to the worker processes a DDP launcher starts from this one."""
        if rank_zero_only.rank == 0 and inherited is None:
            os.environ[RUN_ENVIRONMENT] = run.to_environment()
            self._exported_environment = True

    def _prepare_evaluation(self, subcommand: str, config: Namespace) -> Namespace:
        ckpt = config.get("ckpt_path")
        source_run: Path | None = None
        if ckpt is not None:
            path = Path(ckpt).expanduser()
            if ckpt in {LAST_CHECKPOINT, BEST_CHECKPOINT}:
                name = config.run_name
                if not name:
                    raise ConfigError(f"--ckpt_path {ckpt} needs --run_name (the run whose checkpoint to use)")
                path = Path(config.run_root) / name / CHECKPOINT_DIR / f"{ckpt}.ckpt"
            if not path.is_file():
                raise ConfigError(f"--ckpt_path {ckpt!r}: no such checkpoint file")
            path = path.resolve()
            config = self._apply_checkpoint_config(config, path)
            config.ckpt_path = str(path)
            if config.get("weights_only") is None:
                config.weights_only = True
            source_run = _run_directory_of(path)
            if ckpt in {LAST_CHECKPOINT, BEST_CHECKPOINT}:
                config.run_name = None
        self._validate(config)
        seed = self._checkpoint_metadata.get("seed", config.get("seed_everything"))
        if source_run is not None:
            default_name = f"{source_run.name}-{subcommand}"
        else:
            default_name = f"{config.data.task}-{config.model.backbone}-s{seed}-{subcommand}"
        inherited = RunDirectory.from_environment()
        if inherited is not None:
            run = inherited
        else:
            name = _check_run_name(config.run_name or default_name)
            if rank_zero_only.rank != 0:
                run = RunDirectory(Path(config.run_root) / name)
            else:
                run = RunDirectory(claim_run_directory(config.run_root, name))
        self.run_directory = run
        config.run_name = run.path.name
        config.run_root = str(run.path.parent)
        self.save_config_kwargs = {"config_filename": run.config_name, "overwrite": False}
        self._export_run(run, inherited)
        return config

    # -- the trainer ---------------------------------------------------------------------
    def _run_metadata(self) -> dict[str, Any]:
        config = self.config[self.subcommand]
        data = json.loads(json.dumps(config.data.as_dict(), default=str))
        seed = config.get("seed_everything")
        if self.subcommand != "fit":  # an evaluation reports the training run's seed
            seed = self._checkpoint_metadata.get("seed", seed)
        return {
            "task": config.data.task,
            "backbone": config.model.backbone,
            "robots": int(config.data.robots),
            "seed": seed,
            "data_seed": config.data.get("data_seed"),
            "run_dir": str(self.run_directory.path),
            "data": data,
        }

    def instantiate_trainer(self, **kwargs: Any) -> pl.Trainer:
        subcommand = self.subcommand
        config = self.config[subcommand]
        run = self.run_directory
        assert run is not None
        metadata = self._run_metadata()
        task, backbone, robots, seed = metadata["task"], metadata["backbone"], metadata["robots"], metadata["seed"]
        checkpoint_dir = run.path / CHECKPOINT_DIR
        callbacks: list[Callback] = []
        if subcommand == "fit":
            last = ModelCheckpoint(
                dirpath=checkpoint_dir,
                filename=LAST_CHECKPOINT,
                save_top_k=0,
                save_last=True,
                every_n_train_steps=int(config.checkpoint_every),
                enable_version_counter=False,
            )
            best = ModelCheckpoint(
                dirpath=checkpoint_dir,
                filename=BEST_CHECKPOINT,
                monitor=BEST_BY[config.get("best_by") or "closed_loop"],
                mode="min",
                save_top_k=1,
                auto_insert_metric_name=False,
                enable_version_counter=False,
            )
            self._checkpoint_callbacks = {"last": last, "best": best}
            callbacks += [last, best]
        last_path = str(checkpoint_dir / f"{LAST_CHECKPOINT}.ckpt") if subcommand == "fit" else None
        self.recorder = RunRecorder(metadata, last_path)
        callbacks.append(self.recorder)

        wandb_run = None
        if subcommand == "fit" and run.resumed and run.checkpoint is not None:
            wandb_run = self._stored_wandb_id(run.checkpoint)
        mode = resolve_wandb_mode(config.get("wandb_mode"))
        self.run_loggers = [
            RunCSVLogger(run.path, keep_before_step=run.resume_step if run.resumed else None),
            create_wandb_logger(
                run.path,
                name=f"{task}-{backbone}-s{seed}",
                group=f"{task}/{backbone}",
                job_type="train" if subcommand == "fit" else "eval",
                tags=[task, backbone, f"n={robots}"],
                mode=mode,
                project=config.get("wandb_project") or "lemurs",
                run_id=wandb_run,
            ),
        ]
        self.save_config_kwargs = {
            **self.save_config_kwargs,
            "wandb_config": {
                "seed": seed,
                "data_seed": metadata["data_seed"],
                "run_dir": str(run.path),
                "subcommand": subcommand,
            },
        }
        trainer_config = {**self._get(self.config_init, "trainer", default={})}
        # trainer.logger: extra Logger instances are added to the run's own; True/False/None mean none
        user_loggers = trainer_config.get("logger")
        if isinstance(user_loggers, Logger):
            user_loggers = [user_loggers]
        if not isinstance(user_loggers, list):
            user_loggers = []
        trainer_config["logger"] = self.run_loggers + [logger for logger in user_loggers if isinstance(logger, Logger)]
        trainer_config["default_root_dir"] = str(run.path)
        user_callbacks = trainer_config.get("callbacks") or []
        if not isinstance(user_callbacks, list):
            user_callbacks = [user_callbacks]
        trainer_config["callbacks"] = list(user_callbacks) + callbacks
        trainer_config.update(kwargs)
        extra = [self._get(self.config_init, c) for c in self._parser(subcommand).callback_keys]
        return self._instantiate_trainer(trainer_config, extra)

    @staticmethod
    def _stored_wandb_id(checkpoint: Path) -> str | None:
        try:
            stored = torch.load(checkpoint, map_location="cpu", weights_only=True)
        except Exception:
            return None
        for key, state in (stored.get("callbacks") or {}).items():
            if "RunRecorder" in str(key) and isinstance(state, dict):
                return state.get("wandb_id")
        return None

    # -- running -------------------------------------------------------------------------
    def _run_subcommand(self, subcommand: str) -> None:
        error: BaseException | None = None
        results: Any = None
        try:
            if subcommand == "fit":
                with warnings.catch_warnings():
                    if self.run_directory is not None and self.run_directory.resumed:
                        warnings.filterwarnings("ignore", message="Checkpoint directory .* exists and is not empty")
                    super()._run_subcommand(subcommand)
            else:
                method = getattr(self.trainer, subcommand)
                results = method(**self._prepare_subcommand_kwargs(subcommand))
        except BaseException as caught:  # recorded in the summary, then re-raised
            error = caught
            raise
        finally:
            try:
                if self.trainer.is_global_zero:
                    if subcommand == "fit":
                        self.summary = self._write_fit_summary(error)
                    else:
                        self.summary = self._write_results(subcommand, results, error)
            finally:
                finish_wandb(self.trainer.loggers, exit_code=0 if error is None else 1)
                self._clear_environment()

    def _clear_environment(self) -> None:
        if self._exported_environment:
            os.environ.pop(RUN_ENVIRONMENT, None)
            self._exported_environment = False

    def _error_message(self, error: BaseException | None) -> str | None:
        if error is None:
            return None
        if isinstance(error, KeyboardInterrupt) or (isinstance(error, SystemExit) and self.trainer.interrupted):
            return "interrupted"
        return f"{type(error).__name__}: {error}"

    def _write_fit_summary(self, error: BaseException | None) -> dict[str, Any]:
        trainer, run, recorder = self.trainer, self.run_directory, self.recorder
        assert run is not None and recorder is not None
        metadata = recorder.metadata
        best = self._checkpoint_callbacks.get("best")
        final = trainer.callback_metrics.get("val_loss")
        summary = {
            "task": metadata["task"],
            "backbone": metadata["backbone"],
            "robots": metadata["robots"],
            "seed": metadata["seed"],
            "data_seed": metadata["data_seed"],
            "parameters": self.model.policy.num_parameters(),
            "steps": int(trainer.global_step),
            "best_val_loss": finite_or_none(self.model.best_val_loss),
            "best_by": BEST_BY[self.config[self.subcommand].get("best_by") or "closed_loop"],
            "best_score": finite_or_none(best.best_model_score) if best is not None else None,
            "final_val_loss": finite_or_none(final),
            "untrained_val_loss": finite_or_none(recorder.untrained_val_loss),
            "wall_time_s": round(recorder.wall_time(), 3),
            "status": "completed" if error is None and not trainer.interrupted else "failed",
            "error": self._error_message(error) or ("interrupted" if trainer.interrupted else None),
            "run_dir": str(run.path.resolve()),
        }
        if run.resumed:
            summary = keep_recorded(summary, run.path / SUMMARY_FILE)
        _write_json(run.path / SUMMARY_FILE, summary)
        return summary

    def _write_results(self, subcommand: str, results: Any, error: BaseException | None) -> dict[str, Any]:
        run = self.run_directory
        assert run is not None and self.recorder is not None
        metadata = self.recorder.metadata
        metrics = {}
        for entry in results or []:
            metrics.update({key: finite_or_none(value) for key, value in entry.items()})
        summary = {
            "subcommand": subcommand,
            "checkpoint": self.config[subcommand].get("ckpt_path"),
            "task": metadata["task"],
            "backbone": metadata["backbone"],
            "robots": metadata["robots"],
            "seed": metadata["seed"],
            "data_seed": metadata["data_seed"],
            "parameters": self.model.policy.num_parameters(),
            "metrics": metrics,
            "status": "completed" if error is None else "failed",
            "error": self._error_message(error),
            "run_dir": str(run.path.resolve()),
        }
        _write_json(run.path / RESULTS_FILE, summary)
        return summary


def _write_json(path: Path, payload: Mapping[str, Any]) -> None:
    atomic_write_text(path, json.dumps(payload, indent=2) + "\n")


# ---------------------------------------------------------------------------------------
# Entry points
# ---------------------------------------------------------------------------------------

SUBCOMMANDS = ("fit", "validate", "test")


def _as_arguments(argv_or_config: Any, subcommand: str) -> Any:
    if isinstance(argv_or_config, (str, os.PathLike)):
        return [subcommand, "--config", os.fspath(argv_or_config)]
    if isinstance(argv_or_config, Mapping):
        return {"subcommand": subcommand, subcommand: dict(argv_or_config)}
    arguments = [str(argument) for argument in argv_or_config]
    if not arguments or arguments[0] not in SUBCOMMANDS:
        arguments = [subcommand, *arguments]
    return arguments


def _start(arguments: Any, datamodule_class: type | None) -> tuple[LemursCLI, BaseException | None]:
    """Build and run a :class:`LemursCLI`; the CLI is returned even when running failed."""
    cli = LemursCLI.__new__(LemursCLI)
    try:
        with warnings.catch_warnings():
            # arguments given from Python while sys.argv holds the caller's own (pytest, a sweep)
            warnings.filterwarnings("ignore", message="LightningCLI's args parameter is intended")
            # validate/test restore the weights only; the training callbacks do not matter there
            warnings.filterwarnings("ignore", message="Be aware that when using `ckpt_path`, callbacks")
            # a deprecation inside Lightning's own pytree helper, once per step otherwise
            warnings.filterwarnings("ignore", message=r".*isinstance\(treespec, LeafSpec\)")
            LemursCLI.__init__(cli, args=arguments, datamodule_class=datamodule_class)
    except ArgumentError as error:
        parser = getattr(cli, "parser", None)
        subcommand = arguments[0] if isinstance(arguments, list) and arguments else None
        options = parser_options(parser, subcommand) if parser is not None else []
        raise ConfigError(explain_parse_error(str(error), options)) from None
    except Exception as error:
        return cli, error
    finally:
        if hasattr(cli, "_exported_environment"):
            cli._clear_environment()
    return cli, None


class ArgumentsChecked(Exception):
    """Stops a check-only CLI once its config is validated (:mod:`lemurs.fit_check`)."""


def run(argv: Any, datamodule_class: type | None = None) -> LemursCLI:
    """Run ``lemurs fit|validate|test`` in this process and return the finished CLI.

    ``argv`` is the argument list starting with the subcommand (``["fit", "--config", …]``)
    or a config dict ``{"subcommand": "fit", "fit": {...}}``. The CLI holds the trained
    ``model``, the ``trainer``, the ``run_directory`` and the ``summary``. Parse errors and
    rejected configs raise :class:`ConfigError` (nothing is generated or trained); a
    diverged run raises :class:`TrainingDiverged` after writing its summary.
    """
    cli, error = _start(argv, datamodule_class)
    if error is not None:
        raise error
    return cli


def fit(argv_or_config: Any, *, raise_on_failure: bool = True, datamodule_class: type | None = None) -> dict[str, Any]:
    """``lemurs fit`` from Python; returns the run's ``summary.json`` contents.

    Args:
        argv_or_config: command-line arguments (with or without the leading ``"fit"``),
            a config file path, or a config dict (the ``fit`` section of a config).
        raise_on_failure: re-raise a training failure (``TrainingDiverged`` …) after the
            summary is written; with False, return the summary with ``status: "failed"``.
        datamodule_class: another LightningDataModule with the same arguments (tests).

    Example::

        summary = fit(["--config", "configs/quickstart.yaml", "--trainer.max_steps", "100"])
    """
    cli, error = _start(_as_arguments(argv_or_config, "fit"), datamodule_class)
    if isinstance(error, RunAlreadyFinished):
        return error.summary
    if error is not None and (raise_on_failure or cli.summary is None):
        raise error
    assert cli.summary is not None
    return cli.summary


def cli_main(argv: Sequence[str] | None = None) -> int:
    """``lemurs fit|validate|test ARGS``: the exit code (0 done, 1 failed, 2 bad config)."""
    arguments = list(sys.argv[1:] if argv is None else argv)
    prog = f"lemurs {arguments[0]}" if arguments and arguments[0] in SUBCOMMANDS else "lemurs"
    try:
        cli, error = _start(arguments, None)
    except ConfigError as config_error:
        print(f"{prog}: error: {config_error} (see '{prog} --help')", file=sys.stderr)
        return 2
    if error is None:
        return 0
    if isinstance(error, RunAlreadyFinished):
        print(f"{prog}: {error}", file=sys.stderr)
        return 0
    if isinstance(error, ConfigError):
        print(f"{prog}: error: {error}", file=sys.stderr)
        return 2
    kept = ""
    if cli.run_directory is not None:
        kept = f" (metrics, config and last good checkpoint kept in {cli.run_directory.path})"
    if isinstance(error, TrainingDiverged):
        print(f"{prog}: {error}{kept}", file=sys.stderr)
        return 1
    raise error


if __name__ == "__main__":
    raise SystemExit(cli_main())
