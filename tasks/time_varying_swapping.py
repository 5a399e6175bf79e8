"""Time-varying swapping (spec §2.2): the swapping task over a disk graph of range l = 2.4 m."""

from __future__ import annotations

from typing import ClassVar

import torch
from torch import Tensor

from .graphs import (
    CELL_LIST_THRESHOLD,
    Graph,
    disk_graph,
    disk_neighbourhoods,
    disk_neighbourhoods_in_slots,
    disk_pairs,
)
from .registry import register_task
from .swapping import SwappingTask


@register_task("time_varying_swapping")
class TimeVaryingSwappingTask(SwappingTask):
    """Swapping with a time-varying communication graph (spec §2.2).

    Starts, goals and the expert variants as :class:`~lemurs.tasks.swapping.SwappingTask`,
    with neighbours recomputed from the current positions at every step:
    N_i(t) = {j : ‖p_i(t) − p_j(t)‖ < l}, l = 2.4 m.

    * release (default): u_i = −0.8 (p_i − p̄_i) − v_i + Σ_{j ∈ N_i(t)} w_ij,
      w_ij,k = (z_k / ‖z‖_σ)(z_k / sqrt(1 + 0.1‖z‖²)) for ‖z‖ < 2 m (z = p_j − p_i), else 0;
    * paper: u_i = −0.8 (p_i − p̄_i) − v_i − Σ_{j ∈ N_i(t)} (p_i − p_j)/sqrt(1 + 0.1‖p_i − p_j‖²).

    Edge weights (the weighted adjacency, exposed for weighted graph shifts such as the GNN):
    A_ij(t) = sigmoid(λ (‖p_i − p_j‖ − l/2)) for ‖p_i − p_j‖ < l, λ = 2.0; the self loop
    gets the formula at distance 0, sigmoid(−λ l/2). **Decision** (spec §2.2): the experts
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

    def graph(self, state: Tensor) -> Graph:
        """Disk graph of range l = 2.4 m with sigmoid weights (see the class docstring)."""
        self._check_state(state)
        return disk_graph(state[..., :2], self.communication_range, self.edge_weight)

    def neighbourhoods(self, state: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """The disk neighbourhoods of :meth:`graph`, padded (:func:`~lemurs.tasks.graphs.disk_neighbourhoods`)."""
        self._check_state(state)
        return disk_neighbourhoods(state[..., :2], self.communication_range, self.edge_weight)

    def neighbourhoods_in_slots(self, state: Tensor, slots: int) -> tuple[Tensor, Tensor, Tensor, Tensor] | None:
        """:meth:`neighbourhoods` in ``slots`` slots for teams of up to 64 robots (dense over the team)."""
        if state.shape[1] > CELL_LIST_THRESHOLD:
            return None
        return disk_neighbourhoods_in_slots(state[..., :2], self.communication_range, self.edge_weight, slots)

    def _neighbour_pairs(self, state: Tensor) -> tuple[Tensor, Tensor]:
        first, second, _ = disk_pairs(
            state[..., :2], self.communication_range, both_directions=False, self_loops=False, sort=False
        )
        return first, second
