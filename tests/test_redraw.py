"""The one NaN-redraw policy (lemurs.tasks.redraw), shared by the dataset generator and the evaluation."""

from __future__ import annotations

import pytest
import torch

from lemurs import data
from lemurs.studies import evaluate
from lemurs.tasks.redraw import MAX_REDRAWS, NonFiniteExpertError, finite_expert_rollouts


class NumberedStartsTask:
    """A task stub: start number k (in draw order) sits at x = k; the expert diverges (NaN)
    from the first ``bad_draws`` starts and stays at rest from the others."""

    name = "stub"
    num_robots = 2
    samples = 4

    def __init__(self, bad_draws: float) -> None:
        self.bad_draws = bad_draws
        self.drawn = 0
        self.samplers: list[str] = []
        self.progress: list[object] = []

    def _draw(self, count: int, which: str) -> tuple[torch.Tensor, torch.Tensor]:
        self.samplers.append(which)
        numbers = torch.arange(self.drawn, self.drawn + count, dtype=torch.float32)
        self.drawn += count
        state = torch.zeros(count, self.num_robots, 4)
        state[:, :, 0] = numbers[:, None]
        return state, state + 100.0

    def sample_initial(self, count, generator=None):
        return self._draw(count, "train")

    def sample_evaluation_initial(self, count, generator=None):
        return self._draw(count, "evaluation")

    def simulate_expert(self, state, goal, steps, progress=False):
        self.progress.append(progress)
        trajectory = state.unsqueeze(0).repeat(steps + 1, 1, 1, 1)
        trajectory[1:, state[:, 0, 0] < self.bad_draws] = float("nan")
        return trajectory


def test_the_first_non_finite_draws_are_redrawn_and_the_others_kept() -> None:
    task = NumberedStartsTask(bad_draws=5)
    state, goal, trajectory, redrawn = finite_expert_rollouts(task, 3, 2, torch.Generator(), progress="bar")
    # draws 0 1 2 all bad -> redraw 3 (3 4 5): 3 4 bad, 5 kept in slot 2 -> redraw 2 (6 7)
    assert state[:, 0, 0].tolist() == [6.0, 7.0, 5.0]
    assert goal[:, 0, 0].tolist() == [106.0, 107.0, 105.0]
    assert redrawn == 5
    assert trajectory.shape == (3, 3, 2, 4) and torch.isfinite(trajectory).all()
    assert torch.equal(trajectory[0], state)
    assert task.samplers == ["train"] * 3
    assert task.progress == ["bar", False, False]  # the progress label goes to the first call only


def test_starts_that_stay_non_finite_are_a_clear_error() -> None:
    task = NumberedStartsTask(bad_draws=float("inf"))
    with pytest.raises(NonFiniteExpertError) as raised:
        finite_expert_rollouts(task, 3, 2, torch.Generator(), evaluation=True, max_redraws=4)
    message = str(raised.value)
    assert "'stub'" in message and "2 robots" in message and "3 of 3 starts" in message and "4 redraws" in message
    assert task.samplers == ["evaluation"] * 5  # the first draw and 4 redraws
    assert isinstance(raised.value, RuntimeError)


def test_the_dataset_generator_and_the_evaluation_share_the_policy() -> None:
    task = NumberedStartsTask(bad_draws=2)
    trajectory, goal, redrawn = data.simulate_split(task, 3, torch.Generator())
    assert redrawn == 2 and trajectory[:, 0, 0, 0].tolist() == [3.0, 4.0, 2.0]  # [trajectories, samples, ...]
    assert trajectory.shape == (3, task.samples, 2, 4)

    task = NumberedStartsTask(bad_draws=2)
    state, goal, expert = evaluate.expert_rollouts(task, 3, 5, seed=0)
    assert task.samplers == ["evaluation"] * 2
    assert state[:, 0, 0].tolist() == [3.0, 4.0, 2.0] and expert.shape == (6, 3, 2, 4)

    always = NumberedStartsTask(bad_draws=float("inf"))
    with pytest.raises(NonFiniteExpertError, match=f"after {MAX_REDRAWS} redraws"):
        evaluate.expert_rollouts(always, 2, 1, seed=0)  # the evaluation no longer gives up silently
    always = NumberedStartsTask(bad_draws=float("inf"))
    with pytest.raises(NonFiniteExpertError, match="2 of 2 starts"):
        data.simulate_split(always, 2, torch.Generator())
