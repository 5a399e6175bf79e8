"""The pair port: learned, bounded forces between neighbours that no potential makes (method §3.1).

The matched head's ``u = −∇_p U + (J_vv − R_vv) v`` can only represent pair forces that are a
potential's gradient. The release swapping expert's pair term is not one: it pushes both robots
of a close pair the same way (method §2.6), and a potential fitted in its place biases the
robots' own spring and damper (the part that dominates on large teams, far from their goals).
The pair port adds, to every robot's control, a learned force from each neighbour's relative
state,

    f_i = Σ_{j ∈ N_i} w_ij · F · tanh(g_θ(s(p_i − p_j), s(v_i − v_j))),   s(y) = y / sqrt(1 + ‖y‖²/ℓ²),

``g_θ`` a small MLP shared by every pair, ``F`` the bound of each component (``pair_force``),
``ℓ`` = :data:`INPUT_SCALE` the length (and speed) beyond which inputs saturate, ``w_ij`` the
graph's edge weight. It reads only the neighbours' states a robot already senses, so the
deployment (:mod:`lemurs.deploy`) computes it locally, and its cost is one MLP call per edge.

What it does to the guarantee: along what the robots execute,
``dH/dt = −vᵀ R_vv v + Σ_i v_i · f_i`` — the closed loop is passive with respect to the port
``(f, v)`` instead of dissipative, and since ``‖f_i‖ ≤ √2 F Σ_j w_ij`` the energy can only rise
while some robot is slower than that force over its damping.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from lemurs.backbones.base import TokenSet

__all__ = ["HIDDEN", "INPUT_SCALE", "PairForce"]

#: Width of the two hidden layers of ``g_θ``.
HIDDEN = 32
#: ℓ [m, m/s]: relative positions and velocities saturate beyond it (far pairs all look alike).
INPUT_SCALE = 2.0
VELOCITY = 2


def saturate(values: Tensor, scale: float = INPUT_SCALE) -> Tensor:
    """``y / sqrt(1 + ‖y‖²/ℓ²)`` over the last dimension: ``y`` near 0, norm below ``ℓ``."""
    return values * torch.rsqrt(1.0 + values.pow(2).sum(-1, keepdim=True) / scale**2)


class PairForce(nn.Module):
    """``f_i = Σ_j w_ij F tanh(g_θ(...))`` over each ego's neighbour slots (module docstring).

    Args:
        bound: ``F``, the largest magnitude of each component of one pair's force [m/s²].

    Shapes:
        tokens.features: ``[N, S, 4]`` the R/J tokens (slot 0 the ego, slot s ``x_i − x_j``);
        output: ``[N, 2]``
    """

    def __init__(self, bound: float) -> None:
        super().__init__()
        if isinstance(bound, bool) or not isinstance(bound, (int, float)) or not bound > 0:
            raise ValueError(f"pair_force must be a positive bound [m/s²] or None, got {bound!r}")
        self.bound = float(bound)
        self.net = nn.Sequential(
            nn.Linear(2 * VELOCITY, HIDDEN), nn.Tanh(), nn.Linear(HIDDEN, HIDDEN), nn.Tanh(), nn.Linear(HIDDEN, VELOCITY)
        )
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for layer in self.net:
            if isinstance(layer, nn.Linear):
                layer.reset_parameters()
        with torch.no_grad():  # no force at initialisation: the head starts as the plain matched one
            self.net[-1].weight.zero_()
            self.net[-1].bias.zero_()

    def forward(self, tokens: TokenSet) -> Tensor:
        features = tokens.features[:, 1:]
        inputs = torch.cat([saturate(features[..., :VELOCITY]), saturate(features[..., VELOCITY:])], dim=-1)
        force = self.bound * torch.tanh(self.net(inputs))
        weight = (tokens.weight[:, 1:] * tokens.mask[:, 1:].to(force.dtype)).unsqueeze(-1)
        return (force * weight).sum(1)
