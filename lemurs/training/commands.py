"""The Python and command-line entry points of ``lemurs fit | validate | test``.

:func:`fit` returns the run's ``summary.json``, :func:`run` the finished
:class:`~lemurs.training.lightning_cli.LemursCLI`, and :func:`cli_main` is the command
(exit code 0 done, 1 failed, 2 bad config).
"""

from __future__ import annotations

import os
import sys
import warnings
from typing import Any, Mapping, Sequence

from jsonargparse import ArgumentError

from lemurs import stopping
from lemurs.stopping import RunStopped
from lemurs.training.errors import ConfigError, TrainingDiverged
from lemurs.training.finetune import FinetuneError
from lemurs.training.fit_help import explain_parse_error, parser_options
from lemurs.training.lightning_cli import LemursCLI
from lemurs.training.resume import RunAlreadyFinished
from lemurs.training.run_directory import CHECKPOINT_DIR, LAST_CHECKPOINT, checkpoint_step

__all__ = ["SUBCOMMANDS", "cli_main", "fit", "run"]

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
        words = arguments if isinstance(arguments, list) else []
        raise ConfigError(explain_parse_error(str(error), options, words)) from None
    except (Exception, RunStopped) as error:
        return cli, error
    finally:
        if hasattr(cli, "_exported_environment"):
            cli._clear_environment()
    return cli, None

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

def _kept_on_stop(cli: LemursCLI, prog: str) -> str:
    """What a stopped run kept, and how to resume it."""
    run = cli.run_directory
    if run is None:
        return ""
    step = getattr(getattr(cli, "trainer", None), "global_step", None)
    where = f" at step {step}" if step is not None else ""
    last = run.path / CHECKPOINT_DIR / f"{LAST_CHECKPOINT}.ckpt"
    if prog != "lemurs fit":
        return f"{where}; the record so far kept in {run.path}"
    if not last.is_file():
        return f"{where} before the first checkpoint; metrics and config kept in {run.path}"
    try:
        saved = f" (step {checkpoint_step(last)})"
    except ConfigError:
        saved = ""
    return (
        f"{where}; checkpoints/last.ckpt{saved}, metrics and config kept in {run.path}; the same command with "
        f"--ckpt_path last --run_name {run.path.name} --run_root {run.path.parent} resumes it"
    )


def cli_main(argv: Sequence[str] | None = None) -> int:
    """``lemurs fit|validate|test ARGS``: the exit code (0 done, 1 failed, 2 bad config, 128 + the
    signal's number when SIGTERM or Ctrl-C stopped it: :mod:`lemurs.stopping`)."""
    arguments = list(sys.argv[1:] if argv is None else argv)
    prog = f"lemurs {arguments[0]}" if arguments and arguments[0] in SUBCOMMANDS else "lemurs"
    try:
        with stopping.stop_on_signals():
            cli, error = _start(arguments, None)
    except RunStopped as stopped:  # before the run had a directory (parsing, checks)
        print(f"{prog}: {stopped}", file=sys.stderr)
        return stopped.exit_code
    except ConfigError as config_error:
        print(f"{prog}: error: {config_error} (see '{prog} --help')", file=sys.stderr)
        return 2
    if error is None:
        return 0
    if isinstance(error, RunAlreadyFinished):
        print(f"{prog}: {error}", file=sys.stderr)
        return 0
    if isinstance(error, RunStopped):
        print(f"{prog}: {error}{_kept_on_stop(cli, prog)}", file=sys.stderr)
        return error.exit_code
    if isinstance(error, ConfigError):
        print(f"{prog}: error: {error}", file=sys.stderr)
        return 2
    kept = ""
    if cli.run_directory is not None:
        kept = f" (metrics, config and last good checkpoint kept in {cli.run_directory.path})"
    if isinstance(error, TrainingDiverged):
        print(f"{prog}: {error}{kept}", file=sys.stderr)
        return 1
    if isinstance(error, FinetuneError):
        where = ""
        if cli.run_directory is not None:
            path = cli.run_directory.path
            where = (
                f" (the imitation run is complete: checkpoints/best.ckpt, metrics and config kept in {path}; the same "
                f"command with --ckpt_path last --run_name {path.name} runs the stage again)"
            )
        print(f"{prog}: the closed-loop tuning stage failed: {' '.join(str(error).split())}{where}", file=sys.stderr)
        return 1
    raise error
