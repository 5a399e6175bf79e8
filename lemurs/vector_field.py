"""What one evaluation of the head's vector field computes, and the field as torchdiffeq reads it
(``lemurs.head``; the compiled field is ``lemurs.compiled.CompiledClosedLoop``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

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
