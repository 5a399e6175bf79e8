"""Demonstration datasets: generation, an on-disk cache, training windows and the DataModule.

* :func:`generate_dataset` simulates the expert of a task (spec §2) from ``trajectories``
  training starts and as many evaluation starts, or reuses a cached copy.
* The cache (``$LEMURS_DATA_DIR`` or ``~/.cache/lemurs/datasets``) holds one directory per
  generation config, named by a hash of the config, with ``demonstrations.pt`` (the tensors)
  and ``metadata.json`` (config, seeds, versions, shapes, sha256 of the tensor file, creation
  time, the demonstrations' own metrics). A directory is written under a temporary name and
  renamed into place, so an entry is either complete or absent; a file whose checksum does
  not match is reported, never silently used or overwritten (``regenerate=True`` /
  ``--regenerate`` replaces it).
* :func:`generate_main` is ``lemurs generate``; ``lemurs cache list | clear`` (:mod:`lemurs.cache`)
  shows and removes entries. ``lemurs generate`` and ``lemurs fit`` print the entry they use,
  its size and the cache's total.
* :class:`DemonstrationDataModule` cuts the trajectories into windows (spec §4) and serves
  the paper's protocol: a new random batch of windows every ``resample_every`` steps, and a
  fixed, seeded subset of evaluation windows for validation and test.

Layout: a split is ``[trajectories, samples, robots, 4]`` (trajectory first, then time), its
goals ``[trajectories, robots, 4]``. Batches are time first (``[window, batch, robots, 4]``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import sys
import time
import uuid
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterator, Sequence

import torch
from torch import Tensor

from lemurs.files import atomic_torch_save, atomic_write_text
from lemurs.registry import UnknownNameError
from lemurs.tasks import TASKS, Task, create_task
from lemurs.tasks.common import check_positive_int
from lemurs.tasks.distances import demonstration_metrics
from lemurs.tasks.redraw import MAX_REDRAWS, finite_expert_rollouts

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


# ---------------------------------------------------------------------------------------
# `lemurs generate`
# ---------------------------------------------------------------------------------------


def _generate_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lemurs generate",
        description="Generate (or reuse) a cached demonstration dataset and print its metrics.",
    )
    parser.add_argument("--task", required=True, help="task name (see `lemurs list`)")
    parser.add_argument("--robots", type=int, default=4, help="team size (default 4)")
    parser.add_argument("--trajectories", type=int, default=400, help="trajectories per split (default 400)")
    parser.add_argument("--samples", type=int, default=250, help="samples per trajectory (default 250)")
    parser.add_argument("--seed", type=int, default=0, help="dataset seed (default 0)")
    parser.add_argument("--variant", default="release", help="expert variant: release (default) or paper")
    parser.add_argument("--step", type=float, default=0.04, help="Euler step in seconds (default 0.04)")
    parser.add_argument("--out", default=None, help="cache directory (default $LEMURS_DATA_DIR or ~/.cache/lemurs/datasets)")
    parser.add_argument("--plot", default=None, metavar="FILE.png", help="plot the first training trajectory")
    parser.add_argument("--regenerate", action="store_true", help="replace an existing (or corrupt) entry")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def generate_main(argv: Sequence[str] | None = None) -> int:
    """``lemurs generate``: returns 0 on success, 2 for bad arguments, 1 for a corrupt cache."""
    parser = _generate_parser()
    try:
        args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as exit_:  # argparse printed the usage error (or --help)
        return int(exit_.code or 0)
    try:
        dataset_config(args.task, args.robots, args.trajectories, args.samples, args.seed, args.variant, args.step)
    except (UnknownNameError, ValueError) as error:
        print(f"lemurs generate: error: {error}", file=sys.stderr)
        return 2
    started = time.perf_counter()
    try:
        dataset = generate_dataset(
            args.task,
            robots=args.robots,
            trajectories=args.trajectories,
            samples=args.samples,
            seed=args.seed,
            variant=args.variant,
            step=args.step,
            cache_dir=args.out,
            progress=not args.quiet,
            regenerate=args.regenerate,
        )
    except DatasetCacheError as error:
        print(f"lemurs generate: error: {error}", file=sys.stderr)
        return 1
    elapsed = time.perf_counter() - started
    generation = float(dataset.metadata.get("generation_seconds", float("nan")))
    from lemurs.cache import usage_line

    print(f"dataset: {dataset.path}")
    print(f"  {usage_line(dataset.path)}")
    print(
        f"  train {list(dataset.train.shape)}, evaluation {list(dataset.evaluation.shape)} "
        f"(ready in {elapsed:.2f} s; generated {dataset.metadata.get('created')} in {generation:.2f} s)"
    )
    for split, metrics in dataset.metadata.get("metrics", {}).items():
        print(
            f"  {split:<10} final distance to goal mean {metrics['final_distance_mean']:.4f} m, "
            f"max {metrics['final_distance_max']:.4f} m; min inter-robot distance "
            f"{metrics['min_inter_robot_distance']:.4f} m"
        )
    if args.plot:
        from lemurs.plotting import plot_trajectories

        config = dataset.config
        plot_trajectories(
            dataset.train[0],
            dataset.train_goal[0],
            args.plot,
            title=f"{config['task']} ({config['variant']} expert), n = {config['robots']}",
        )
        print(f"plot: {args.plot}")
    return 0


# ---------------------------------------------------------------------------------------
# Windows and the DataModule
# ---------------------------------------------------------------------------------------


def window_starts(samples: int, window: int, stride: int) -> Tensor:
    """Start samples of the windows cut from one trajectory of ``samples`` samples.

    ``stride == window`` gives non-overlapping windows (spec §4: the transition between two
    windows is never trained on); ``stride < window`` overlaps them and includes it.
    """
    if window > samples:
        raise ValueError(f"window ({window}) is longer than the trajectories ({samples} samples)")
    return torch.arange(0, samples - window + 1, stride)


def gather_windows(
    trajectories: Tensor, goals: Tensor, trajectory_index: Tensor, start: Tensor, window: int
) -> dict[str, Tensor]:
    """Cut windows and return a batch.

    Shapes:
        trajectories ``[L, K, n, 4]``, goals ``[L, n, 4]``, trajectory_index / start ``[B]``
        returns ``{"trajectory": [window, B, n, 4], "goal": [B, n, 4]}``
    """
    time_index = start[:, None] + torch.arange(window)[None, :]  # [B, window]
    cut = trajectories[trajectory_index[:, None], time_index]  # [B, window, n, 4]
    return {"trajectory": cut.transpose(0, 1).contiguous(), "goal": goals[trajectory_index].contiguous()}


class ResampledWindows(torch.utils.data.IterableDataset):
    """Endless stream of training batches: a new random batch every ``resample_every`` steps.

    The same batch (the same tensors) is yielded ``resample_every`` times in a row, then a
    fresh one is drawn — the paper's protocol (spec §4). Windows of a batch are drawn
    without replacement (with replacement only if ``batch_size`` exceeds the windows).
    """

    def __init__(
        self,
        trajectories: Tensor,
        goals: Tensor,
        window: int,
        stride: int,
        batch_size: int,
        resample_every: int,
        seed: int,
    ) -> None:
        super().__init__()
        self.trajectories = trajectories
        self.goals = goals
        self.window = window
        self.starts = window_starts(trajectories.shape[1], window, stride)
        self.batch_size = batch_size
        self.resample_every = resample_every
        self.seed = seed

    @property
    def num_windows(self) -> int:
        return self.trajectories.shape[0] * self.starts.numel()

    def draw(self, generator: torch.Generator) -> dict[str, Tensor]:
        total = self.num_windows
        if self.batch_size <= total:
            chosen = torch.randperm(total, generator=generator)[: self.batch_size]
        else:
            chosen = torch.randint(0, total, (self.batch_size,), generator=generator)
        per_trajectory = self.starts.numel()
        return gather_windows(
            self.trajectories, self.goals, chosen // per_trajectory, self.starts[chosen % per_trajectory], self.window
        )

    def __iter__(self) -> Iterator[dict[str, Tensor]]:
        generator = torch.Generator().manual_seed(self.seed)
        while True:
            batch = self.draw(generator)
            for _ in range(self.resample_every):
                yield batch


class MixedWindows(torch.utils.data.IterableDataset):
    """Batches of the training team size with batches of other team sizes mixed in.

    Yields ``{"trajectory", "goal", "extra": [batch of size n_1, batch of size n_2, …]}``:
    the main stream's batch plus one batch of every other stream, each drawn as
    :class:`ResampledWindows` does with its own seed (the loss weighs them per robot,
    :meth:`lemurs.training.LemursModule.compute_loss`).
    """

    def __init__(self, main: ResampledWindows, others: Sequence[ResampledWindows]) -> None:
        super().__init__()
        self.main = main
        self.others = list(others)

    def __iter__(self) -> Iterator[dict[str, Tensor]]:
        streams = [iter(self.main), *(iter(other) for other in self.others)]
        while True:
            batch, *extra = (next(stream) for stream in streams)
            yield {**batch, "extra": extra}


class _Batches(torch.utils.data.Dataset):
    def __init__(self, batches: list[dict[str, Tensor]]) -> None:
        self.batches = batches

    def __len__(self) -> int:
        return len(self.batches)

    def __getitem__(self, index: int) -> dict[str, Tensor]:
        return self.batches[index]


def _build_datamodule_class() -> type:
    """Define :class:`DemonstrationDataModule` (imports Lightning, which takes seconds).

    Deferred so that ``lemurs generate`` and the tasks do not pay Lightning's import time;
    ``lemurs.data.DemonstrationDataModule`` resolves it on first access (module
    ``__getattr__``), for imports, LightningCLI class paths and pickling alike.
    """
    import lightning.pytorch as pl

    class DemonstrationDataModule(pl.LightningDataModule):
        """Windows of a task's demonstrations for Lightning (spec §4).

        Args:
            task, robots, variant, trajectories, samples, step, data_seed: the dataset
                (:func:`generate_dataset`; ``data_seed`` is its ``seed``).
            window: samples per window (the paper: 5).
            window_stride: samples between window starts; ``None`` = ``window`` (non-overlapping,
                as in the paper). A stride < window also trains on the transitions between windows.
            batch_size: windows per training batch (the paper: 200); also the validation batch size.
            resample_every: optimizer steps between two new training batches (the paper: 100).
            eval_windows: size of the fixed validation / test subset of evaluation windows.
            eval_seed: seed of that subset (independent of the training seed).
            mixed_robots: other team sizes whose demonstrations (same task, options and
                seed) are mixed into every training batch, ``batch_size · robots / n`` windows
                each (so every size brings as many robot-windows); validation stays at ``robots``.
                Only for backbones that work at any team size.
            cache_dir: dataset cache root (default ``$LEMURS_DATA_DIR`` or ``~/.cache/lemurs/datasets``).

        The train loader is endless (an ``IterableDataset`` with ``batch_size=None``): bound
        training with ``max_steps`` and validate with an integer ``val_check_interval`` (and
        ``check_val_every_n_epoch=None``). Its seed is ``PL_GLOBAL_SEED`` (set by Lightning's
        ``seed_everything``) when set, else drawn from torch's global generator, offset by the
        global rank: the same training seed gives the same batches, whatever the model.

        A batch is ``{"trajectory": [window, batch, robots, 4], "goal": [batch, robots, 4]}``.
        ``datamodule.task`` is the :class:`~lemurs.tasks.Task` (available before ``setup``);
        ``datamodule.dataset`` the :class:`DemonstrationDataset` after ``setup``.
        """

        def __init__(
            self,
            task: str = "fixed_swapping",
            robots: int = 4,
            variant: str = "release",
            trajectories: int = 400,
            samples: int = 250,
            step: float = 0.04,
            data_seed: int = 0,
            window: int = 5,
            window_stride: int | None = None,
            batch_size: int = 200,
            resample_every: int = 100,
            eval_windows: int = 200,
            eval_seed: int = 1234,
            mixed_robots: list[int] | None = None,
            cache_dir: str | None = None,
        ) -> None:
            super().__init__()
            self._config = dataset_config(task, robots, trajectories, samples, data_seed, variant, step)
            self.mixed_robots = sorted({check_positive_int(n, "mixed_robots") for n in (mixed_robots or [])} - {robots})
            for size in self.mixed_robots:
                dataset_config(task, size, trajectories, samples, data_seed, variant, step)  # the task accepts it
            if isinstance(window, bool) or not isinstance(window, int) or window < 2:
                raise ValueError(f"window must be an integer ≥ 2 (samples per training window), got {window!r}")
            if window > samples:
                raise ValueError(f"window ({window}) is longer than the trajectories ({samples} samples)")
            stride = window if window_stride is None else window_stride
            check_positive_int(stride, "window_stride")
            check_positive_int(batch_size, "batch_size")
            check_positive_int(resample_every, "resample_every")
            check_positive_int(eval_windows, "eval_windows")
            self.save_hyperparameters()
            self.task_name = self._config["task"]
            self.window = window
            self.window_stride = stride
            self.batch_size = batch_size
            self.resample_every = resample_every
            self.eval_windows = eval_windows
            self.eval_seed = eval_seed
            self.cache_dir = cache_dir
            self.dataset: DemonstrationDataset | None = None
            self.mixed_datasets: dict[int, DemonstrationDataset] = {}
            self._task: Task | None = None
            self._evaluation_batches: list[dict[str, Tensor]] | None = None

        # -- the task and the data ---------------------------------------------------------
        @property
        def task(self) -> Task:
            """The :class:`~lemurs.tasks.Task` of the demonstrations (built lazily)."""
            if self._task is None:
                config = self._config
                self._task = create_task(
                    config["task"], robots=config["robots"], variant=config["variant"], step=config["step"],
                    samples=config["samples"],
                )
            return self._task

        def _generate(self, progress: bool, robots: int | None = None) -> DemonstrationDataset:
            config = self._config
            return generate_dataset(
                config["task"],
                robots=config["robots"] if robots is None else robots,
                trajectories=config["trajectories"],
                samples=config["samples"],
                seed=config["seed"],
                variant=config["variant"],
                step=config["step"],
                cache_dir=self.cache_dir,
                progress=progress,
            )

        def prepare_data(self) -> None:
            """Generate the datasets into the cache if they are not there (rank 0 only); say where."""
            from lemurs.cache import usage_line

            for size in [None, *self.mixed_robots]:
                dataset = self._generate(progress=True, robots=size)
                if dataset.path is not None:
                    print(usage_line(dataset.path), file=sys.stderr)

        def setup(self, stage: str | None = None) -> None:
            """Load the (cached) dataset and fix the evaluation windows."""
            if self.dataset is None:
                self.dataset = self._generate(progress=False)
            for size in self.mixed_robots:
                if size not in self.mixed_datasets:
                    self.mixed_datasets[size] = self._generate(progress=False, robots=size)
            if self._evaluation_batches is None:
                self._evaluation_batches = self._fixed_evaluation_batches()

        def _require_setup(self) -> DemonstrationDataset:
            if self.dataset is None:
                self.setup()
            assert self.dataset is not None
            return self.dataset

        # -- loaders ---------------------------------------------------------------------
        def _training_seed(self) -> int:
            rank = 0
            if getattr(self, "trainer", None) is not None:
                rank = int(getattr(self.trainer, "global_rank", 0) or 0)
            env_seed = os.environ.get("PL_GLOBAL_SEED")
            if env_seed is not None and env_seed.strip().lstrip("-").isdigit():
                base = int(env_seed)
            else:
                base = int(torch.randint(0, 2**62, (1,)).item())
            return split_seed(base, f"train-windows-{rank}")

        def train_windows(self, seed: int | None = None) -> ResampledWindows | MixedWindows:
            """The endless training stream (see the class docstring for the seed)."""
            dataset = self._require_setup()
            seed = self._training_seed() if seed is None else seed
            main = ResampledWindows(
                dataset.train, dataset.train_goal, self.window, self.window_stride, self.batch_size, self.resample_every, seed
            )
            if not self.mixed_robots:
                return main
            robots = self._config["robots"]
            others = [
                ResampledWindows(
                    self.mixed_datasets[size].train,
                    self.mixed_datasets[size].train_goal,
                    self.window,
                    self.window_stride,
                    max(1, self.batch_size * robots // size),
                    self.resample_every,
                    split_seed(seed, f"mixed-{size}"),
                )
                for size in self.mixed_robots
            ]
            return MixedWindows(main, others)

        def train_dataloader(self) -> torch.utils.data.DataLoader:
            return torch.utils.data.DataLoader(self.train_windows(), batch_size=None)

        def _fixed_evaluation_batches(self) -> list[dict[str, Tensor]]:
            dataset = self._require_setup()
            starts = window_starts(dataset.evaluation.shape[1], self.window, self.window_stride)
            total = dataset.evaluation.shape[0] * starts.numel()
            generator = torch.Generator().manual_seed(self.eval_seed)
            chosen = torch.randperm(total, generator=generator)[: self.eval_windows]
            per_trajectory = starts.numel()
            batches = []
            for chunk in chosen.split(self.batch_size):
                batches.append(
                    gather_windows(
                        dataset.evaluation,
                        dataset.evaluation_goal,
                        chunk // per_trajectory,
                        starts[chunk % per_trajectory],
                        self.window,
                    )
                )
            return batches

        def val_dataloader(self) -> torch.utils.data.DataLoader:
            """A fixed, seeded subset of ``eval_windows`` evaluation windows, in batches."""
            self._require_setup()
            if self._evaluation_batches is None:
                self._evaluation_batches = self._fixed_evaluation_batches()
            return torch.utils.data.DataLoader(_Batches(self._evaluation_batches), batch_size=None)

        def test_dataloader(self) -> torch.utils.data.DataLoader:
            """The same windows as :meth:`val_dataloader`."""
            return self.val_dataloader()

    DemonstrationDataModule.__module__ = __name__
    DemonstrationDataModule.__qualname__ = "DemonstrationDataModule"
    return DemonstrationDataModule


_DATAMODULE_CLASS: type | None = None


def __getattr__(name: str) -> Any:
    global _DATAMODULE_CLASS
    if name == "DemonstrationDataModule":
        if _DATAMODULE_CLASS is None:
            _DATAMODULE_CLASS = _build_datamodule_class()
        globals()["DemonstrationDataModule"] = _DATAMODULE_CLASS
        return _DATAMODULE_CLASS
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "DatasetCacheError",
    "DemonstrationDataModule",
    "DemonstrationDataset",
    "MixedWindows",
    "ResampledWindows",
    "dataset_config",
    "default_cache_dir",
    "generate_dataset",
    "generate_demonstrations",
    "generate_main",
    "load_dataset",
    "simulate_split",
    "split_seed",
    "window_starts",
]
