"""``LemursCLI``: the LightningCLI behind ``lemurs fit | validate | test``.

Typed from the signatures of :class:`~lemurs.training.module.LemursModule` and
:class:`~lemurs.training.datamodule.DemonstrationDataModule` (stacked ``--config`` files,
dotted overrides, ``--print_config``). ``data.task``, ``data.robots``, ``data.variant`` and
``data.step`` are linked into the model, so they are set once. Backbone and task names are
checked against the registries, and the policy is built once as a dry run, before any data
is generated. The run directory it claims or resumes is described in :mod:`lemurs.training`.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from typing import Any, Literal, Optional

import lightning.pytorch as pl
import torch
from jsonargparse import ArgumentError, Namespace
from jsonargparse.typing import PositiveInt
from lightning.pytorch.callbacks import Callback, ModelCheckpoint
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI
from lightning.pytorch.loggers import Logger
from lightning.fabric.utilities.exceptions import MisconfigurationException
from lightning.pytorch.utilities.rank_zero import rank_zero_only

from lemurs.backbones import BACKBONES
from lemurs.registry import UnknownNameError
from lemurs.tasks import TASKS
from lemurs.training.callbacks import CHECKPOINT_RUN_KEY, RunConfigCallback, RunRecorder
from lemurs.training.datamodule import DemonstrationDataModule
from lemurs.training.errors import ArgumentsChecked, ConfigError
from lemurs.training.fit_help import LemursArgumentParser
from lemurs.training.loggers import RunCSVLogger, create_wandb_logger, finish_wandb, resolve_wandb_mode
from lemurs.checkpoints import TUNED_CHECKPOINT
from lemurs.training.finetune import FinetuneError
from lemurs.training.module import CLOSED_LOOP_SEED, LemursModule, module_keys
from lemurs.training.resume import refuse_finished_run
from lemurs.training.run_directory import (
    BEST_CHECKPOINT,
    CHECKPOINT_DIR,
    LAST_CHECKPOINT,
    RUN_ENVIRONMENT,
    SUMMARY_FILE,
    RunDirectory,
    check_run_name,
    claim_run_directory,
    resolve_fit_run,
    run_directory_of,
)
from lemurs.training.startup import THREADS_HELP, announce_start
from lemurs.training.summary import write_fit_summary, write_results
from lemurs.training.trainer_options import check_trainer_options
from lemurs.training.tuning_stage import ClosedLoopTuning, check_tuning, tune_run

__all__ = ["BEST_BY", "LINKED_DATA_KEYS", "LemursCLI"]

#: Keys of the data module that are linked into the model (set once, under ``data.``).
LINKED_DATA_KEYS = ("task", "robots", "variant", "step")
#: ``--best_by``: the metric that chooses ``best.ckpt``.
BEST_BY = {"closed_loop": "val_final_distance", "closed_loop_tracking": "val_tracking_loss", "val_loss": "val_loss"}



class LemursCLI(LightningCLI):
    """LightningCLI for ``lemurs fit | validate | test`` (the run directory: :mod:`lemurs.training`).

    Top-level options besides LightningCLI's: ``--run_root``, ``--run_name``,
    ``--wandb_mode offline|online|disabled`` (default: ``WANDB_MODE``, else offline),
    ``--wandb_project``, ``--checkpoint_every`` (steps between ``last.ckpt`` saves) and
    ``--tuning.*`` (:class:`~lemurs.training.tuning_stage.ClosedLoopTuning`: the closed-loop
    tuning stage after imitation, off unless ``tuning.steps`` > 0).
    """

    def __init__(self, args: Any = None, datamodule_class: type | None = None) -> None:
        self.run_directory: RunDirectory | None = None
        self.summary: dict[str, Any] | None = None
        self.run_loggers: list[Logger] = []
        self.recorder: RunRecorder | None = None
        self._checkpoint_callbacks: dict[str, ModelCheckpoint] = {}
        self._exported_environment = False
        self._checkpoint_metadata: dict[str, Any] = {}
        self._tuning_record: dict[str, Any] | None = None
        no_exit = {"exit_on_error": False}
        super().__init__(
            model_class=LemursModule,
            datamodule_class=datamodule_class or DemonstrationDataModule,
            save_config_callback=RunConfigCallback,
            parser_class=LemursArgumentParser,
            # no sanity check: the untrained validation loss is recorded instead, and the closed-loop
            # validation it would run first costs minutes before the first training step
            trainer_defaults={"inference_mode": False, "num_sanity_val_steps": 0},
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
        parser.add_argument("--threads", type=Optional[PositiveInt], default=None, help=THREADS_HELP)
        parser.add_argument(
            "--best_by",
            type=Literal["closed_loop", "closed_loop_tracking", "val_loss"],
            default="closed_loop",
            help="what chooses checkpoints/best.ckpt: closed_loop (val_final_distance, the final distance to the "
            "goals after 10 s under what the robots execute), closed_loop_tracking (val_tracking_loss, the test "
            "loss per robot against the expert over those 10 s; both need model.closed_loop_robots) or val_loss",
        )
        parser.add_class_arguments(ClosedLoopTuning, "tuning", instantiate=False, fail_untyped=True)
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
        announce_start(config, subcommand, rank_zero_only.rank == 0)  # its threads; what it compiles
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
        check_trainer_options(config.trainer)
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
        options = {key: model[key] for key in module_keys() if key in model}
        try:
            with torch.random.fork_rng(devices=[]):
                module = LemursModule(**options)  # dry runs: nothing is generated, the seeded generator untouched
        except (ValueError, TypeError, UnknownNameError) as error:
            raise ConfigError(f"the model config cannot build a policy: {error}") from None
        best_by = config.get("best_by") or "closed_loop"
        if best_by.startswith("closed_loop") and not module.closed_loop_robots:
            raise ConfigError(
                f"--best_by {best_by} needs the closed-loop validation: set model.closed_loop_robots "
                "(e.g. [4, 12]) or choose --best_by val_loss"
            )
        try:
            check_tuning(self._tuning(config), module.policy)
        except (FinetuneError, TypeError) as error:
            raise ConfigError(f"the tuning config is invalid: {error}") from None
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

    def _tuning_pending(self, run: RunDirectory, config: Namespace) -> bool:
        """A resumed run whose imitation finished but whose tuning stage did not (it failed or was
        interrupted): resuming it runs the stage, not nothing."""
        if not run.resumed or not self._tuning(config).steps or (run.path / CHECKPOINT_DIR / TUNED_CHECKPOINT).is_file():
            return False
        try:
            return json.loads((run.path / SUMMARY_FILE).read_text()).get("status") != "completed"
        except (OSError, ValueError):
            return False

    @staticmethod
    def _tuning(config: Namespace) -> ClosedLoopTuning:
        tuning = config.get("tuning")
        return ClosedLoopTuning(**(tuning.as_dict() if isinstance(tuning, Namespace) else dict(tuning or {})))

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
        keys = module_keys()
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
            base = Path(config.run_root) / check_run_name(run_name)
            last = base / CHECKPOINT_DIR / f"{LAST_CHECKPOINT}.ckpt"
            if ckpt == LAST_CHECKPOINT:
                run = RunDirectory(base, last if last.is_file() else None, 0, True)
            else:
                run = RunDirectory(base, None if ckpt is None else Path(ckpt).expanduser().resolve())
        else:
            run = resolve_fit_run(config.run_root, run_name, ckpt)
            if not self._tuning_pending(run, config):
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
            source_run = run_directory_of(path)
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
            name = check_run_name(config.run_name or default_name)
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
        try:
            return self._instantiate_trainer(trainer_config, extra)
        except (MisconfigurationException, ValueError) as error:  # a Trainer option Lightning rejects
            raise ConfigError(f"the trainer config is invalid: {' '.join(str(error).split())}") from None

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
                self._tune()
            else:
                method = getattr(self.trainer, subcommand)
                results = method(**self._prepare_subcommand_kwargs(subcommand))
        except BaseException as caught:  # recorded in the summary, then re-raised
            error = caught
            raise
        finally:
            try:
                if self.trainer.is_global_zero:
                    run, recorder = self.run_directory, self.recorder
                    assert run is not None and recorder is not None
                    if subcommand == "fit":
                        best_by = BEST_BY[self.config[subcommand].get("best_by") or "closed_loop"]
                        best = self._checkpoint_callbacks.get("best")
                        self.summary = write_fit_summary(
                            run, self.trainer, recorder, self.model, best_by, best, error, tuning=self._tuning_record
                        )
                    else:
                        checkpoint = self.config[subcommand].get("ckpt_path")
                        self.summary = write_results(
                            run, recorder, self.model, subcommand, checkpoint, results, error, self.trainer.interrupted
                        )
            finally:
                finish_wandb(self.trainer.loggers, exit_code=0 if error is None else 1)
                self._clear_environment()

    def _tune(self) -> None:
        """The closed-loop tuning stage (:mod:`lemurs.training.tuning_stage`) after a completed fit
        (on rank 0 only: the tuning is plain torch, one process)."""
        tuning = self._tuning(self.config["fit"])
        if not tuning.steps or self.trainer.interrupted or not self.trainer.is_global_zero:
            return
        best = self._checkpoint_callbacks.get("best")
        path = Path(best.best_model_path) if best is not None and best.best_model_path else None
        if path is None or not path.is_file():
            raise FinetuneError("tuning needs checkpoints/best.ckpt, which no validation wrote; lower trainer.val_check_interval")
        model = self.model
        self._tuning_record = tune_run(
            path, tuning, closed_loop_robots=model.closed_loop_robots, closed_loop_trials=model.closed_loop_trials,
            closed_loop_seed=CLOSED_LOOP_SEED, loggers=self.trainer.loggers, first_step=int(self.trainer.global_step),
            progress=True,
        )  # fmt: skip

    def _clear_environment(self) -> None:
        if self._exported_environment:
            os.environ.pop(RUN_ENVIRONMENT, None)
            self._exported_environment = False
