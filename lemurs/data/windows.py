"""Training windows cut from demonstrations (method §4), Lightning-free.

Batches are time first: ``{"trajectory": [window, batch, robots, 4], "goal": [batch, robots, 4]}``.
"""

from __future__ import annotations

from typing import Iterator, Sequence

import torch
from torch import Tensor

__all__ = ["FixedBatches", "MixedWindows", "ResampledWindows", "gather_windows", "window_starts"]


def window_starts(samples: int, window: int, stride: int) -> Tensor:
    """Start samples of the windows cut from one trajectory of ``samples`` samples.

    ``stride == window`` gives non-overlapping windows (method §4: the transition between two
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
    fresh one is drawn — the paper's protocol (method §4). Windows of a batch are drawn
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
    :meth:`lemurs.training.module.LemursModule.compute_loss`).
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


class FixedBatches(torch.utils.data.Dataset):
    """A fixed list of batches, served in order (the validation and test windows)."""

    def __init__(self, batches: list[dict[str, Tensor]]) -> None:
        self.batches = batches

    def __len__(self) -> int:
        return len(self.batches)

    def __getitem__(self, index: int) -> dict[str, Tensor]:
        return self.batches[index]
