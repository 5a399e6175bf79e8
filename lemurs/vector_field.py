"""What one evaluation of the head's vector field computes, and the field as torchdiffeq reads it
(``lemurs.head``; the compiled field is ``lemurs.compiled.CompiledClosedLoop``), and the plain
Euler integration of such a field."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

from lemurs.backbones import TokenSet


@dataclass
class Evaluation:
    """Everything one evaluation of the head computes.

    Shapes:
        flow: ``[B, n, 4]``, ``(J − R)∇H``
        gradient: ``[B, n, 4]``, ``∇H``
        energy: ``[B]``, ``H``
    """

    flow: Tensor
    gradient: Tensor
    energy: Tensor
    tokens: TokenSet
    r_encoding: Tensor
    j_encoding: Tensor


class ClosedLoop(nn.Module):
    """The right-hand side ``f(t, x)`` handed to torchdiffeq (a module, for the adjoint)."""

    def __init__(self, policy: Any, goal: Tensor, dynamics: str | None = None) -> None:
        super().__init__()
        self.policy = policy
        self.goal = goal
        self.dynamics = dynamics

    def forward(self, time: Tensor, state: Tensor) -> Tensor:
        return self.policy.vector_field(state, self.goal, self.dynamics)


def euler_rollout(field: nn.Module, start: Tensor, times: Tensor) -> Tensor:
    """Forward Euler on the grid ``times``: ``x_{k+1} = x_k + (t_{k+1} − t_k) f(t_k, x_k)``.

    The same arithmetic as torchdiffeq's ``odeint(..., method="euler")`` on that grid (whose
    outputs at the grid points are the steps themselves), without its per-step bookkeeping
    (about 45 µs a step on one CPU thread); gradients flow through it as through ``odeint``.

    Shapes:
        start: ``[B, n, 4]``; times: ``[K + 1]``; output: ``[K + 1, B, n, 4]``
    """
    states = [start]
    for index in range(times.shape[0] - 1):
        states.append(states[-1] + (times[index + 1] - times[index]) * field(times[index], states[-1]))
    return torch.stack(states)
