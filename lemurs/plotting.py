"""Trajectory plots (paper Fig. 2): every robot's path, its start (circle) and goal (cross).

Uses matplotlib's non-interactive Agg backend, so it works on headless machines.
"""

from __future__ import annotations

import os
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from torch import Tensor  # noqa: E402


def _first_team(trajectory: Tensor, goal: Tensor | None) -> tuple[Tensor, Tensor | None]:
    """Reduce ``[K, B, n, 4]`` / ``[B, n, 4]`` to the first team; ``[K, n, 4]`` passes."""
    trajectory = torch.as_tensor(trajectory).detach().cpu().float()
    if trajectory.dim() == 4:
        trajectory = trajectory[:, 0]
    if trajectory.dim() != 3 or trajectory.shape[-1] < 2:
        raise ValueError(f"trajectory must be [samples, robots, 4] or [samples, batch, robots, 4], got {list(trajectory.shape)}")
    if goal is not None:
        goal = torch.as_tensor(goal).detach().cpu().float()
        if goal.dim() == 3:
            goal = goal[0]
        if goal.shape[0] != trajectory.shape[1]:
            raise ValueError(f"goal has {goal.shape[0]} robots, the trajectory {trajectory.shape[1]}")
    return trajectory, goal


def plot_trajectories(
    trajectory: Tensor,
    goal: Tensor | None,
    path: str | os.PathLike[str] | None = None,
    title: str | None = None,
    ax: Any = None,
) -> Any:
    """Draw each robot's path with its start (circle) and goal (cross).

    Args:
        trajectory: ``[samples, robots, 4]`` or ``[samples, batch, robots, 4]`` (the first
            team is drawn).
        goal: ``[robots, 4]`` or ``[batch, robots, 4]``; ``None`` draws no goals.
        path: save the figure there (PNG, 150 dpi) when given.
        title: axes title.
        ax: draw into these axes instead of a new figure.

    Returns:
        the matplotlib ``Figure``.
    """
    trajectory, goal = _first_team(trajectory, goal)
    own_figure = ax is None
    if own_figure:
        figure, ax = plt.subplots(figsize=(6, 6))
    else:
        figure = ax.figure
    robots = trajectory.shape[1]
    colours = plt.get_cmap("tab10" if robots <= 10 else "turbo")
    for robot in range(robots):
        colour = colours(robot % 10) if robots <= 10 else colours(robot / max(1, robots - 1))
        x, y = trajectory[:, robot, 0].numpy(), trajectory[:, robot, 1].numpy()
        ax.plot(x, y, color=colour, linewidth=1.2, alpha=0.9)
        ax.plot(x[0], y[0], "o", color=colour, markersize=6, markerfacecolor="none", markeredgewidth=1.5)
        if goal is not None:
            ax.plot(goal[robot, 0].item(), goal[robot, 1].item(), "x", color=colour, markersize=7, markeredgewidth=1.8)
    ax.plot([], [], "ko", markerfacecolor="none", label="start")
    if goal is not None:
        ax.plot([], [], "kx", label="goal")
    ax.plot([], [], "k-", label="path")
    ax.legend(loc="best", fontsize=8, framealpha=0.8)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title)
    if path is not None:
        figure.tight_layout()
        os.makedirs(os.path.dirname(os.fspath(path)) or ".", exist_ok=True)
        figure.savefig(os.fspath(path), dpi=150)
    if own_figure and path is not None:
        plt.close(figure)
    return figure


def plot_side_by_side(
    expert: Tensor,
    learned: Tensor,
    goal: Tensor | None,
    path: str | os.PathLike[str] | None = None,
    titles: tuple[str, str] = ("expert", "learned"),
) -> Any:
    """Expert (left) and learned (right) trajectories of the same start, as in paper Fig. 2.

    Shapes:
        expert, learned: ``[samples, robots, 4]`` or ``[samples, batch, robots, 4]`` (the
        learned one may have another number of samples); goal ``[robots, 4]`` / ``[batch, robots, 4]``
    """
    figure, axes = plt.subplots(1, 2, figsize=(11, 5.5))
    plot_trajectories(expert, goal, title=titles[0], ax=axes[0])
    plot_trajectories(learned, goal, title=titles[1], ax=axes[1])
    for axis in axes:  # each panel scaled to its own paths: a far-off robot never shrinks the other
        axis.set_aspect("equal", adjustable="datalim")
    figure.tight_layout()
    if path is not None:
        figure.savefig(os.fspath(path), dpi=150)
        plt.close(figure)
    return figure


__all__ = ["plot_side_by_side", "plot_trajectories"]
