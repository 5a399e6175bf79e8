"""Expert rollouts from finite starts: the one redraw policy of the dataset generator and the
evaluation (method §2.4).

A start whose expert trajectory is not finite (two robots exactly coincident make the
expert's repulsion blow up) is replaced by a fresh start from the same generator, at most
:data:`MAX_REDRAWS` rounds; starts still non-finite after that are an error that names the
task, the team size and how many starts stayed non-finite.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

#: Rounds of redrawing the starts whose expert trajectory is not finite.
MAX_REDRAWS = 100


class NonFiniteExpertError(RuntimeError):
    """Starts whose expert trajectory stayed non-finite after :data:`MAX_REDRAWS` redraws."""


def finite_expert_rollouts(
    task: Any,
    count: int,
    steps: int,
    generator: torch.Generator,
    *,
    evaluation: bool = False,
    progress: bool | str = False,
    max_redraws: int = MAX_REDRAWS,
) -> tuple[Tensor, Tensor, Tensor, int]:
    """``count`` seeded starts of ``task`` and the expert's rollouts from them, all finite.

    Starts come from ``task.sample_evaluation_initial`` when ``evaluation`` else
    ``task.sample_initial``; the expert runs ``steps`` steps (``progress`` is passed to the
    first ``task.simulate_expert`` call). A start whose trajectory holds NaN or inf is
    replaced, with its goal, by a fresh draw; the others are kept as drawn.

    Returns:
        ``(state [count, n, 4], goal [count, n, 4], trajectory [steps + 1, count, n, 4],
        redrawn)``, ``redrawn`` the number of starts replaced (a start replaced twice counts twice).

    Raises:
        NonFiniteExpertError: some starts are still non-finite after ``max_redraws`` rounds.
    """
    sampler = task.sample_evaluation_initial if evaluation else task.sample_initial
    state, goal = sampler(count, generator)
    trajectory = task.simulate_expert(state, goal, steps, progress=progress)
    bad = ~torch.isfinite(trajectory).all(dim=(0, 2, 3))
    redrawn = 0
    rounds = 0
    while bool(bad.any()):
        if rounds == max_redraws:
            raise NonFiniteExpertError(
                f"task {task.name!r} with {task.num_robots} robots: {int(bad.sum())} of {count} starts still give a "
                f"non-finite expert trajectory after {max_redraws} redraws"
            )
        rounds += 1
        index = bad.nonzero().squeeze(1)
        redrawn += index.numel()
        new_state, new_goal = sampler(index.numel(), generator)
        new_trajectory = task.simulate_expert(new_state, new_goal, steps)
        state[index], goal[index], trajectory[:, index] = new_state, new_goal, new_trajectory
        still_bad = ~torch.isfinite(new_trajectory).all(dim=(0, 2, 3))
        bad = torch.zeros_like(bad)
        bad[index[still_bad]] = True
    return state, goal, trajectory, redrawn


__all__ = ["MAX_REDRAWS", "NonFiniteExpertError", "finite_expert_rollouts"]
