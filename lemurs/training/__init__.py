"""The training room: Lightning, the run directory and ``lemurs fit | validate | test``.

* :mod:`~lemurs.training.module` — :class:`LemursModule`, a policy trained on demonstration
  windows (method §4); :mod:`~lemurs.training.closed_loop` — its closed-loop validation and
  expert relabelling; :mod:`~lemurs.training.datamodule` — :class:`DemonstrationDataModule`,
  the windows of :mod:`lemurs.data` for Lightning.
* :mod:`~lemurs.training.run_directory`, :mod:`~lemurs.training.resume`,
  :mod:`~lemurs.training.summary`, :mod:`~lemurs.training.callbacks`,
  :mod:`~lemurs.training.loggers` — the run directory below, resuming without losing
  records, ``summary.json`` / ``results.json``, what a run records, its CSV and wandb logs.
* :mod:`~lemurs.training.tuning_stage` — the closed-loop tuning as the last stage of a fit
  (``tuning.steps``; :mod:`~lemurs.training.finetune` is the same as its own command).
* :mod:`~lemurs.training.lightning_cli` — :class:`LemursCLI`; :mod:`~lemurs.training.fit_help`
  and :mod:`~lemurs.training.fit_check` — ``--help``, one-line option errors, checking
  arguments without running (sweeps); :mod:`~lemurs.training.commands` — :func:`fit`,
  :func:`run` and :func:`cli_main`.

The run directory (shared with ``lemurs sweep``, ``lemurs compare`` and ``lemurs evaluate``)
is ``run_root/run_name`` (``--run_root``, default ``runs``; ``--run_name``, default
``{task}-{backbone}-s{seed}``); an existing directory gets a suffix ``-2``, ``-3``, … unless
the run resumes it (``--ckpt_path last`` or a checkpoint inside it). It holds::

    config.yaml                 the full resolved config (a resume writes config-resume-N.yaml)
    metrics.csv                 one row per logged step: step, train_loss, val_loss, ...
    checkpoints/last.ckpt       every ``--checkpoint_every`` steps and at the end
    checkpoints/best.ckpt       the best by ``--best_by`` (the imitation policy)
    checkpoints/tuned.ckpt      with ``tuning.steps``: best.ckpt tuned on its 10 s closed loop
    wandb/                      the wandb run (offline unless asked otherwise)
    summary.json                written when fit ends, status "completed" or "failed"

A checkpoint alone rebuilds the policy: ``lemurs.checkpoints.load_policy(path)`` (the module
stores ``policy_config`` in its hyper-parameters and keeps the policy at ``self.policy``).

Rows of ``metrics.csv`` are indexed by Lightning's logging step: the row of step ``s`` holds
the training loss of the batch before update ``s + 1`` and, on validation steps, ``val_loss``
after that update; ``untrained_val_loss`` (the validation loss before any update, on the same
windows) sits in row 0. A resume keeps the rows before the checkpoint's step and re-logs the
rest, so the step column stays continuous (the file as it was is kept beside it).

A resume never loses what the run recorded (:mod:`lemurs.training.resume`): a run whose last checkpoint
is already at ``max_steps`` is left exactly as it is (``lemurs fit`` says so and exits 0; raise
``--trainer.max_steps`` to train further) — unless its config has a tuning stage that did not
finish, which then runs, a resumed summary keeps the lowest ``best_val_loss``,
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

from lemurs.losses import window_loss
from lemurs.training.callbacks import CHECKPOINT_RUN_KEY, RunConfigCallback, RunRecorder
from lemurs.training.commands import SUBCOMMANDS, cli_main, fit, run
from lemurs.training.datamodule import DemonstrationDataModule
from lemurs.training.errors import ArgumentsChecked, ConfigError, TrainingDiverged
from lemurs.training.lightning_cli import BEST_BY, LINKED_DATA_KEYS, LemursCLI
from lemurs.training.module import CLOSED_LOOP_SEED, LemursModule
from lemurs.training.resume import RunAlreadyFinished
from lemurs.training.run_directory import (
    BEST_CHECKPOINT,
    CHECKPOINT_DIR,
    LAST_CHECKPOINT,
    RESULTS_FILE,
    RUN_ENVIRONMENT,
    SUMMARY_FILE,
    RunDirectory,
    checkpoint_step,
    claim_run_directory,
    resolve_fit_run,
)
from lemurs.training.summary import SUMMARY_KEYS

__all__ = [
    "BEST_BY",
    "BEST_CHECKPOINT",
    "CHECKPOINT_DIR",
    "CHECKPOINT_RUN_KEY",
    "CLOSED_LOOP_SEED",
    "LAST_CHECKPOINT",
    "LINKED_DATA_KEYS",
    "RESULTS_FILE",
    "RUN_ENVIRONMENT",
    "SUBCOMMANDS",
    "SUMMARY_FILE",
    "SUMMARY_KEYS",
    "ArgumentsChecked",
    "ConfigError",
    "DemonstrationDataModule",
    "LemursCLI",
    "LemursModule",
    "RunAlreadyFinished",
    "RunConfigCallback",
    "RunDirectory",
    "RunRecorder",
    "TrainingDiverged",
    "checkpoint_step",
    "claim_run_directory",
    "cli_main",
    "fit",
    "resolve_fit_run",
    "run",
    "window_loss",
]
