"""Time-varying swapping (method §2.2): the swapping task over a disk graph of range l = 2.4 m."""

from __future__ import annotations

from typing import ClassVar

import torch
from torch import Tensor

from .base import DiskGraphTask
from .graphs import disk_pairs
from .registry import register_task
from .swapping import SwappingTask


@register_task("time_varying_swapping")
class TimeVaryingSwappingTask(DiskGraphTask, SwappingTask):
    """Swapping with a time-varying communication graph (method §2.2).

    Starts, goals and the expert variants as :class:`~lemurs.tasks.swapping.SwappingTask`,
    with neighbours recomputed from the current positions at every step:
    N_i(t) = {j : ‖p_i(t) − p_j(t)‖ < l}, l = 2.4 m.

    * release (default): u_i = −0.8 (p_i − p̄_i) − v_i + Σ_{j ∈ N_i(t)} w_ij,
      w_ij,k = (z_k / ‖z‖_σ)(z_k / sqrt(1 + 0.1‖z‖²)) for ‖z‖ < 2 m (z = p_j − p_i), else 0;
    * paper: u_i = −0.8 (p_i − p̄_i) − v_i − Σ_{j ∈ N_i(t)} (p_i − p_j)/sqrt(1 + 0.1‖p_i − p_j‖²).

    Edge weights (the weighted adjacency, exposed for weighted graph shifts such as the GNN):
    A_ij(t) = sigmoid(λ (‖p_i − p_j‖ − l/2)) for ‖p_i − p_j‖ < l, λ = 2.0; the self loop
    gets the formula at distance 0, sigmoid(−λ l/2). **Decision** (method §2.2): the experts
    sum over neighbours *unweighted*; the weights only describe the graph.

    Shapes:
        state, goal ``[B, n, 4]``; control ``[B, n, 2]``
    """

    name = "time_varying_swapping"
    time_varying = True
    communication_range: ClassVar[float] = 2.4  # l
    weight_slope: ClassVar[float] = 2.0  # λ

    def edge_weight(self, distance: Tensor) -> Tensor:
        """A_ij = sigmoid(λ (d − l/2)) for a distance d < l (``[E] → [E]``)."""
        return torch.sigmoid(self.weight_slope * (distance - self.communication_range / 2.0))

    def _neighbour_pairs(self, state: Tensor) -> tuple[Tensor, Tensor]:
        first, second, _ = disk_pairs(
            state[..., :2], self.communication_range, both_directions=False, self_loops=False, sort=False
        )
        return first, second
