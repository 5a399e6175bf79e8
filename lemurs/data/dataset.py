"""Demonstration datasets: the expert's rollouts (method §2) and their on-disk cache.

* :func:`generate_dataset` simulates the expert of a task from ``trajectories`` training
  starts and as many evaluation starts, or reuses a cached copy.
* The cache (``$LEMURS_DATA_DIR`` or ``~/.cache/lemurs/datasets``) holds one directory per
  generation config, named by a hash of the config, with ``demonstrations.pt`` (the tensors)
  and ``metadata.json`` (config, seeds, versions, shapes, sha256 of the tensor file, creation
  time, the demonstrations' own metrics). A directory is written under a temporary name and
  renamed into place, so an entry is either complete or absent; a file whose checksum does
  not match is reported, never silently used or overwritten (``regenerate=True`` /
  ``--regenerate`` replaces it).

Layout: a split is ``[trajectories, samples, robots, 4]`` (trajectory first, then time), its
goals ``[trajectories, robots, 4]``.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
import uuid
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from lemurs.files import atomic_torch_save, atomic_write_text
from lemurs.tasks import TASKS, Task, create_task
from lemurs.tasks.base import check_positive_int
from lemurs.tasks.distances import demonstration_metrics
from lemurs.tasks.redraw import MAX_REDRAWS, finite_expert_rollouts

__all__ = [
    "DATA_FILE",
    "FORMAT_VERSION",
    "METADATA_FILE",
    "SPLITS",
    "DatasetCacheError",
    "DemonstrationDataset",
    "config_key",
    "dataset_config",
    "default_cache_dir",
    "entry_directory",
    "generate_dataset",
    "generate_demonstrations",
    "load_dataset",
    "simulate_split",
    "split_seed",
]

#: Bumped whenever the stored tensors or their meaning change (part of the cache key).
FORMAT_VERSION = 1
DATA_FILE = "demonstrations.pt"
METADATA_FILE = "metadata.json"
SPLITS = ("train", "evaluation")


class DatasetCacheError(RuntimeError):
    """A cache entry exists but is unreadable or fails its checksum."""


@dataclass
class DemonstrationDataset:
    """Expert demonstrations of one task configuration.

    Shapes:
        train, evaluation: ``[trajectories, samples, robots, 4]`` (p_x, p_y, v_x, v_y)
        train_goal, evaluation_goal: ``[trajectories, robots, 4]`` ([p̄, 0, 0])
    """

    train: Tensor
    train_goal: Tensor
    evaluation: Tensor
    evaluation_goal: Tensor
    metadata: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None

    @property
    def config(self) -> dict[str, Any]:
        return dict(self.metadata.get("config", {}))

    @property
    def task(self) -> Task:
        """The :class:`Task` that generated the data."""
        config = self.config
        return create_task(
            config["task"],
            robots=config["robots"],
            variant=config["variant"],
            step=config["step"],
            samples=config["samples"],
        )

    def __repr__(self) -> str:
        return (
            f"DemonstrationDataset(task={self.config.get('task')!r}, train={list(self.train.shape)}, "
            f"evaluation={list(self.evaluation.shape)}, path={str(self.path) if self.path else None!r})"
        )


# ---------------------------------------------------------------------------------------
# Configs, keys, seeds
# ---------------------------------------------------------------------------------------


def default_cache_dir() -> Path:
    """``$LEMURS_DATA_DIR`` if set, else ``~/.cache/lemurs/datasets``."""
    configured = os.environ.get("LEMURS_DATA_DIR")
    return Path(configured).expanduser() if configured else Path.home() / ".cache" / "lemurs" / "datasets"



def dataset_config(
    task: str,
    robots: int = 4,
    trajectories: int = 400,
    samples: int = 250,
    seed: int = 0,
    variant: str = "release",
    step: float = 0.04,
) -> dict[str, Any]:
    """The canonical, validated generation config (the cache key is a hash of it).

    Raises :class:`ValueError` (bad numbers, unknown variant) or
    :class:`~lemurs.registry.UnknownNameError` (unknown task) with the valid choices.
    """
    built = create_task(task, robots=robots, variant=variant, step=step, samples=samples)
    check_positive_int(trajectories, "trajectories")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return {
        "task": TASKS.resolve(task),
        "robots": built.num_robots,
        "variant": built.variant,
        "step": built.step,
        "samples": built.samples,
        "trajectories": trajectories,
        "seed": seed,
        "format_version": FORMAT_VERSION,
    }


def config_key(config: dict[str, Any]) -> str:
    """First 16 hex digits of the sha256 of the canonical JSON of ``config``."""
    text = json.dumps(config, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def entry_directory(config: dict[str, Any], cache_dir: str | os.PathLike[str] | None = None) -> Path:
    """Where the cache entry of ``config`` lives (it may not exist yet)."""
    root = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    name = f"{config['task']}-n{config['robots']}-{config['variant']}-{config_key(config)}"
    return root / name


def split_seed(seed: int, split: str) -> int:
    """The generator seed of one split, derived from the dataset seed (distinct per split)."""
    digest = hashlib.sha256(f"lemurs:{seed}:{split}".encode()).digest()
    return int.from_bytes(digest[:8], "little") & ((1 << 63) - 1)


def _package_version() -> str:
    try:
        from importlib.metadata import PackageNotFoundError, version

        try:
            return version("lemurs")
        except PackageNotFoundError:
            pass
    except ImportError:  # pragma: no cover
        pass
    return "0+unknown"


# ---------------------------------------------------------------------------------------
# Generation (no cache)
# ---------------------------------------------------------------------------------------


def simulate_split(
    task: Task,
    trajectories: int,
    generator: torch.Generator,
    evaluation: bool = False,
    progress: bool | str = False,
) -> tuple[Tensor, Tensor, int]:
    """Sample ``trajectories`` starts and simulate the expert for ``task.samples`` samples.

    Trajectories that contain NaN or inf (two robots exactly coincident) are redrawn from
    fresh starts (:func:`lemurs.tasks.redraw.finite_expert_rollouts`, at most
    :data:`MAX_REDRAWS` rounds, then a :class:`~lemurs.tasks.redraw.NonFiniteExpertError`).

    Returns:
        ``(trajectory [trajectories, samples, robots, 4], goal [trajectories, robots, 4],
        redrawn)`` where ``redrawn`` counts the replaced trajectories.
    """
    _, goal, trajectory, redrawn = finite_expert_rollouts(
        task, trajectories, task.samples - 1, generator, evaluation=evaluation, progress=progress
    )
    return trajectory.transpose(0, 1).contiguous(), goal, redrawn


def generate_demonstrations(config: dict[str, Any], progress: bool = False) -> tuple[dict[str, Tensor], dict[str, Any]]:
    """Simulate both splits of a :func:`dataset_config` (no cache involved).

    Returns ``(tensors, info)``: the four tensors of :class:`DemonstrationDataset` and
    ``{"seeds", "redrawn", "metrics", "generation_seconds"}`` for the metadata.
    """
    task = create_task(
        config["task"], robots=config["robots"], variant=config["variant"], step=config["step"], samples=config["samples"]
    )
    started = time.perf_counter()
    tensors: dict[str, Tensor] = {}
    info: dict[str, Any] = {"seeds": {}, "redrawn": {}, "metrics": {}}
    for split in SPLITS:
        seed = split_seed(config["seed"], split)
        generator = torch.Generator().manual_seed(seed)
        label = f"{config['task']} n={config['robots']} {split}" if progress else False
        trajectory, goal, redrawn = simulate_split(
            task, config["trajectories"], generator, evaluation=split == "evaluation", progress=label
        )
        tensors[split] = trajectory
        tensors[f"{split}_goal"] = goal
        info["seeds"][split] = seed
        info["redrawn"][split] = redrawn
        info["metrics"][split] = demonstration_metrics(trajectory.transpose(0, 1), goal)
    info["generation_seconds"] = time.perf_counter() - started
    return tensors, info


# ---------------------------------------------------------------------------------------
# The cache
# ---------------------------------------------------------------------------------------


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _corrupt(path: Path, problem: str) -> DatasetCacheError:
    return DatasetCacheError(
        f"dataset cache entry is corrupt: {path}: {problem}. Regenerate it with "
        f"`lemurs generate ... --regenerate` (Python: regenerate=True), or delete {path.parent}."
    )


def load_dataset(directory: str | os.PathLike[str]) -> DemonstrationDataset:
    """Load and verify one cache entry (checksum and shapes against its metadata).

    Raises :class:`DatasetCacheError` naming the bad file if anything does not match.
    """
    directory = Path(directory)
    metadata_path = directory / METADATA_FILE
    data_path = directory / DATA_FILE
    try:
        metadata = json.loads(metadata_path.read_text())
    except FileNotFoundError:
        raise _corrupt(metadata_path, "the metadata file is missing") from None
    except (OSError, ValueError) as error:
        raise _corrupt(metadata_path, f"the metadata cannot be read ({error})") from None
    if not data_path.is_file():
        raise _corrupt(data_path, "the tensor file is missing")
    expected = metadata.get("sha256")
    actual = _sha256(data_path)
    if actual != expected:
        raise _corrupt(
            data_path,
            f"sha256 {actual[:12]}… does not match {str(expected)[:12]}… recorded in {METADATA_FILE} "
            "(truncated or modified)",
        )
    try:
        tensors = torch.load(data_path, map_location="cpu", weights_only=True)
    except Exception as error:  # checksum matched but unreadable: still corrupt
        raise _corrupt(data_path, f"the tensors cannot be loaded ({error})") from None
    shapes = metadata.get("shapes", {})
    for name in ("train", "train_goal", "evaluation", "evaluation_goal"):
        if name not in tensors or list(tensors[name].shape) != shapes.get(name):
            raise _corrupt(data_path, f"tensor {name!r} is missing or its shape differs from the metadata")
    return DemonstrationDataset(
        train=tensors["train"],
        train_goal=tensors["train_goal"],
        evaluation=tensors["evaluation"],
        evaluation_goal=tensors["evaluation_goal"],
        metadata=metadata,
        path=directory,
    )


def _write_entry(directory: Path, tensors: dict[str, Tensor], metadata: dict[str, Any], replace: bool) -> Path:
    """Write an entry atomically: build it in a temporary directory, then rename it."""
    directory.parent.mkdir(parents=True, exist_ok=True)
    temporary = directory.parent / f".tmp-{directory.name}-{uuid.uuid4().hex[:8]}"
    temporary.mkdir()
    try:
        data_path = temporary / DATA_FILE
        atomic_torch_save(tensors, data_path)  # on disk before the folder is renamed
        metadata = dict(metadata, sha256=_sha256(data_path), file=DATA_FILE)
        atomic_write_text(temporary / METADATA_FILE, json.dumps(metadata, indent=2, sort_keys=True) + "\n")
        if replace and directory.exists():
            trash = directory.parent / f".old-{directory.name}-{uuid.uuid4().hex[:8]}"
            os.rename(directory, trash)
            os.rename(temporary, directory)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            try:
                os.rename(temporary, directory)
            except OSError:
                if not directory.exists():
                    raise
                # another process finished the same entry first: keep theirs
                shutil.rmtree(temporary, ignore_errors=True)
    except BaseException:
        shutil.rmtree(temporary, ignore_errors=True)
        raise
    return directory


def generate_dataset(
    task: str,
    robots: int = 4,
    trajectories: int = 400,
    samples: int = 250,
    seed: int = 0,
    variant: str = "release",
    step: float = 0.04,
    cache_dir: str | os.PathLike[str] | None = None,
    progress: bool = True,
    regenerate: bool = False,
) -> DemonstrationDataset:
    """Generate the demonstrations of a task, or load them from the cache.

    Args:
        task: registered task name; robots, variant, step, samples: the task's options.
        trajectories: trajectories per split (the paper: 400 training + 400 evaluation).
        seed: dataset seed; each split's generator seed is derived from it (:func:`split_seed`).
            Training starts come from ``task.sample_initial``, evaluation starts from
            ``task.sample_evaluation_initial``.
        cache_dir: cache root (default :func:`default_cache_dir`).
        progress: tqdm bars during generation.
        regenerate: replace an existing entry (also a corrupt one).

    Returns:
        a :class:`DemonstrationDataset` whose ``path`` is the cache entry.

    Raises:
        DatasetCacheError: the entry exists but is corrupt and ``regenerate`` is false.
    """
    config = dataset_config(task, robots, trajectories, samples, seed, variant, step)
    directory = entry_directory(config, cache_dir)
    if directory.exists() and not regenerate:
        return load_dataset(directory)
    tensors, info = generate_demonstrations(config, progress=progress)
    metadata = {
        "config": config,
        "key": config_key(config),
        "seed": config["seed"],
        "format_version": FORMAT_VERSION,
        "package_version": _package_version(),
        "torch_version": torch.__version__,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "shapes": {name: list(value.shape) for name, value in tensors.items()},
        "layout": "[trajectories, samples, robots, 4] = (p_x, p_y, v_x, v_y); goals [trajectories, robots, 4]",
        **info,
    }
    _write_entry(directory, tensors, metadata, replace=regenerate)
    return load_dataset(directory)
