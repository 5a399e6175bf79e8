"""The Lightning DataModule over a task's demonstration windows (method §4).

It cuts the trajectories of :func:`lemurs.data.generate_dataset` into windows and serves the
paper's protocol: a new random batch of windows every ``resample_every`` steps, and a fixed,
seeded subset of evaluation windows for validation and test.
"""

from __future__ import annotations

import os
import sys

import lightning.pytorch as pl
import torch
from torch import Tensor

from lemurs.data.cache import usage_line
from lemurs.data.dataset import DemonstrationDataset, dataset_config, generate_dataset, split_seed
from lemurs.data.windows import FixedBatches, MixedWindows, ResampledWindows, gather_windows, window_starts
from lemurs.tasks import Task, create_task
from lemurs.tasks.base import check_positive_int

__all__ = ["DemonstrationDataModule"]


class DemonstrationDataModule(pl.LightningDataModule):
    """Windows of a task's demonstrations for Lightning (method §4).

    Args:
        task, robots, variant, trajectories, samples, step, data_seed: the dataset
            (:func:`~lemurs.data.generate_dataset`; ``data_seed`` is its ``seed``).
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
        return torch.utils.data.DataLoader(FixedBatches(self._evaluation_batches), batch_size=None)

    def test_dataloader(self) -> torch.utils.data.DataLoader:
        """The same windows as :meth:`val_dataloader`."""
        return self.val_dataloader()
