"""Training losses on demonstration windows, by name (``model.loss``; method §4).

A loss is a function ``(policy, trajectory, goal) -> (loss, rollout)`` registered with
:func:`register_loss`; the LightningModule calls the one named by ``model.loss``. Each rolls
the window out from its first (demonstrated) sample with the policy's solver (Euler by
default) and backpropagates through the solver.

- ``window`` (the paper's): the squared state error summed over robots and coordinates,
  averaged over windows and samples.
- ``goal_relative``: the same error of each window divided by its start's squared distance to
  the goal state per robot (plus ``0.1²`` m²), so windows near the goal — which decide where the
  robots end up after 10 s, yet carry tiny absolute errors — weigh as much as windows in transit.
"""

from __future__ import annotations

from typing import Callable

from torch import Tensor

from lemurs.registry import Registry

Loss = Callable[..., tuple[Tensor, Tensor]]
LOSSES: Registry[tuple[Tensor, Tensor]] = Registry("loss", entry_point_group="lemurs.losses")
register_loss = LOSSES.register

#: Floor of ``goal_relative``'s scale, m² per robot (a window starting at the goal).
GOAL_RELATIVE_FLOOR = 0.01


def list_losses() -> list[str]:
    """Names of every registered loss, sorted."""
    return LOSSES.names()


def _check_window(trajectory: Tensor) -> None:
    if trajectory.dim() != 4 or trajectory.shape[-1] != 4:
        raise ValueError(f"trajectory must be [window, batch, robots, 4], got {list(trajectory.shape)}")
    if trajectory.shape[0] < 2:
        raise ValueError(f"a window needs at least 2 samples to define a loss, got {trajectory.shape[0]}")


def _window_errors(policy, trajectory: Tensor, goal: Tensor) -> tuple[Tensor, Tensor]:
    """Per-window mean over samples ``1 … w − 1`` of the summed squared state error, ``[B]``, and the rollout."""
    _check_window(trajectory)
    prediction = policy.rollout(trajectory[0], goal, trajectory.shape[0] - 1)
    error = (prediction[1:] - trajectory[1:]).pow(2).sum(dim=(-1, -2))  # [window - 1, batch]
    return error.mean(dim=0), prediction


@register_loss("window")
def window_loss(policy, trajectory: Tensor, goal: Tensor) -> tuple[Tensor, Tensor]:
    """The demonstration loss of method §4 on a batch of windows.

    ``L = 1/(B (w − 1)) Σ_b Σ_{r=1}^{w−1} ‖x_b(rT) − x̄_b(rT)‖²`` (robots and the 4
    coordinates summed), rolled out from each window's first sample.

    Shapes:
        trajectory: ``[window, batch, robots, 4]`` (time first); goal: ``[batch, robots, 4]``
        returns: the loss ``[]`` and the rollout ``[window, batch, robots, 4]``
    """
    errors, prediction = _window_errors(policy, trajectory, goal)
    return errors.mean(), prediction


@register_loss("goal_relative")
def goal_relative_loss(policy, trajectory: Tensor, goal: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`window_loss` with each window's error divided by
    ``s_b = ‖x_b(0) − x̄‖² / n + 0.01`` (its start's squared distance to the goal state per robot,
    m²), times the batch mean of ``s_b`` so the loss keeps the window loss's scale.

    Shapes: as :func:`window_loss`.
    """
    errors, prediction = _window_errors(policy, trajectory, goal)
    start = trajectory[0]
    scale = (start - goal).pow(2).sum(dim=(-1, -2)) / start.shape[1] + GOAL_RELATIVE_FLOOR  # [batch]
    return (errors / scale).mean() * scale.mean().detach(), prediction
