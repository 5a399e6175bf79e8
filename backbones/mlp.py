"""The MLP baseline of the paper (Sec. Results, Appendix; spec §3 "Baselines")."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from . import register_backbone
from .base import Backbone, TokenSet

#: Standard deviation of the initial weights of the baselines' layer (the authors' 0.01).
INITIAL_WEIGHT_STD = 0.01
#: Key of the relative team slots in a :class:`TokenSet`'s cache (shared by R, J and H).
_SLOTS_KEY = "team_slots"


def team_slots(tokens: TokenSet) -> Tensor:
    """Relative team slot of every token: ``k = (member − ego) mod n``.

    Slot ``k`` of ego ``i`` holds robot ``(i + k) mod n``; padding tokens get the extra slot
    ``n``, which :func:`place_in_team_slots` discards. Cached on the token set, so the R, J
    and H encoders of one evaluation compute it once.

    Shapes:
        output: ``[N, S]`` (long, values ``0..n``)
    """
    if _SLOTS_KEY not in tokens._cache:
        robots = tokens.num_robots
        member = tokens.member_robot
        slots = (member - member[:, :1]) % robots
        tokens._cache[_SLOTS_KEY] = torch.where(tokens.mask, slots, robots)
    return tokens._cache[_SLOTS_KEY]


def place_in_team_slots(features: Tensor, slots: Tensor, robots: int) -> Tensor:
    """Scatter each ego's tokens into its ``n`` relative team slots.

    Robots outside the ego's neighbourhood ``S_i`` (and padding) stay zero tokens.

    Shapes:
        features: ``[N, S, F]``; slots: ``[N, S]`` from :func:`team_slots`
        output: ``[N, n, F]``
    """
    egos, _, width = features.shape
    placed = features.new_zeros(egos, robots + 1, width)
    placed = placed.scatter(1, slots.unsqueeze(-1).expand(-1, -1, width), features)
    return placed[:, :robots]


def gather_from_team_slots(encoded: Tensor, slots: Tensor) -> Tensor:
    """The inverse of :func:`place_in_team_slots`: each token takes its slot's encoding.

    Padding tokens (slot ``n``) take the encoding of slot ``n − 1``: the head ignores
    padding encodings.

    Shapes:
        encoded: ``[N, n, D]``; slots: ``[N, S]`` from :func:`team_slots`
        output: ``[N, S, D]``
    """
    index = slots.clamp(max=encoded.shape[1] - 1).unsqueeze(-1).expand(-1, -1, encoded.shape[-1])
    return encoded.gather(1, index)


def check_team_size_argument(name: str, team_size: int | None) -> int:
    """Fixed-size baselines need ``team_size``; a clear error when it is missing or invalid."""
    if team_size is None:
        raise ValueError(
            f"backbone {name!r} is sized by the team (paper Appendix): pass team_size, the number of robots "
            f"it is built for (lemurs.create_policy passes the task's team size)"
        )
    if isinstance(team_size, bool) or not isinstance(team_size, int) or team_size < 1:
        raise ValueError(f"backbone {name!r}: team_size must be a positive integer, got {team_size!r}")
    return team_size


@register_backbone("mlp")
class MLP(Backbone):
    r"""One bias-free dense layer over the whole team, as seen from each ego.

    For ego ``i`` the tokens of all ``n`` robots are placed in ``n`` slots by robot index
    relative to the ego (slot ``k`` = robot ``(i + k) mod n``); robots outside ``S_i`` are
    zero tokens. The ``[n, F]`` slot matrix ``X_i`` is flattened slot-major and

    .. math::
        Y_i = \alpha\big(W \operatorname{vec}(X_i)\big),\qquad
        W \in \mathbb{R}^{(D n) \times (F n)}

    reshaped to ``n`` slot encodings of ``D`` features; each token of ``S_i`` takes its
    slot's encoding. R and J: ``(4n) × (16n)``, H: ``(6n) × (25n)`` (paper Appendix), so a
    policy at n = 4 has ``1024 + 1024 + 2400 = 4448`` parameters.

    **Decision**: ``α = swish`` after the layer and weights drawn from ``N(0, 0.01²)``, both
    as in the authors' MLP and GNN. The layer is unbounded, so the untrained flow grows
    like ``|Δx|⁵`` (``Z = B Bᵀ`` quadratic, ``∇H`` cubic in the encodings). With PyTorch's
    default ``U(±1/sqrt(F n))`` the untrained closed loop of fixed swapping (n = 4) has
    flows of 10³–10⁵ m/s² at the start and Euler (T = 0.04 s) diverges within 3 steps
    (within 3–30 steps on the other two tasks); at 0.01 the flows start below 4 m/s².
    Slots are relative to the ego so that every robot applies the same weights to its own
    neighbourhood (the policy stays distributed); the weights are still sized by ``n``, so
    the backbone refuses other team sizes.

    Args:
        in_features: ``F``, features per token (4 for R and J, 6 for H).
        out_features: ``D``, encodings per token (16 for R and the general J, 25 for H).
        team_size: ``n``, the team size the weights are built for (required).

    Shapes:
        input: :class:`TokenSet` with features ``[N, S, F]`` of teams of ``n`` robots
        output: ``[N, S, D]`` (padding rows arbitrary; the head ignores them)
    """

    any_team_size = False
    default_j_form = "general"

    def __init__(self, in_features: int, out_features: int, *, role: str = "R", team_size: int | None = None) -> None:
        team_size = check_team_size_argument(getattr(type(self), "registry_name", type(self).__name__), team_size)
        super().__init__(in_features, out_features, role=role, team_size=team_size)
        self.layer = nn.Linear(in_features * team_size, out_features * team_size, bias=False)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        nn.init.normal_(self.layer.weight, mean=0.0, std=INITIAL_WEIGHT_STD)

    def mix(self, tokens: TokenSet, placed: Tensor) -> Tensor:
        """What the layer sees: the slot matrix itself (the GNN pre-multiplies it by a shift).

        Shapes:
            placed: ``[N, n, F]``; output: ``[N, n, F]``
        """
        return placed

    def forward(self, tokens: TokenSet) -> Tensor:
        self.check_team_size(tokens)
        robots = self.team_size
        slots = team_slots(tokens)
        placed = place_in_team_slots(tokens.features, slots, robots)
        mixed = self.mix(tokens, placed)
        encoded = F.silu(self.layer(mixed.flatten(1))).view(-1, robots, self.out_features)
        return gather_from_team_slots(encoded, slots)

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, team_size={self.team_size}"
