"""The run directory: where a run writes, which directory it claims and what it resumes.

The contract (``run_root/run_name``, the ``-2``, ``-3``, … suffixes, ``--ckpt_path last``)
is in :mod:`lemurs.training`'s docstring.
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch

from lemurs.training.errors import ConfigError
from lemurs.training.resume import existing_runs

__all__ = [
    "BEST_CHECKPOINT",
    "CHECKPOINT_DIR",
    "LAST_CHECKPOINT",
    "RESULTS_FILE",
    "RUN_ENVIRONMENT",
    "SUMMARY_FILE",
    "RunDirectory",
    "checkpoint_step",
    "check_run_name",
    "claim_run_directory",
    "resolve_fit_run",
    "run_directory_of",
]

CHECKPOINT_DIR = "checkpoints"
LAST_CHECKPOINT = "last"
BEST_CHECKPOINT = "best"
SUMMARY_FILE = "summary.json"
RESULTS_FILE = "results.json"
#: Environment variable through which a DDP launcher process hands its run to its workers.
RUN_ENVIRONMENT = "LEMURS_RUN"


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


def check_run_name(run_name: str) -> str:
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
    check_run_name(run_name)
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


def run_directory_of(checkpoint: Path) -> Path | None:
    """The run directory a checkpoint lives in (``RUN/checkpoints/x.ckpt``), if any."""
    if checkpoint.parent.name == CHECKPOINT_DIR and (checkpoint.parent.parent / "config.yaml").is_file():
        return checkpoint.parent.parent
    return None

