"""Fixed swapping (method §2.1): two columns swap to the diagonally opposite slots over a fixed ring."""

from __future__ import annotations

from torch import Tensor

from .graphs import Graph, ring_graph, ring_pairs
from .registry import register_task
from .swapping import SwappingTask


@register_task("fixed_swapping")
class FixedSwappingTask(SwappingTask):
    """Fixed swapping: robots in two columns swap sides; the graph is the ring i ↔ (i ± 1) mod n.

    Starts, goals and the two expert variants (``release`` default, ``paper``) are those of
    :class:`~lemurs.tasks.swapping.SwappingTask`; the sums run over the ring neighbours:

    * release: u_i = −0.8 (p_i − p̄_i) − v_i + Σ_{j = i ± 1} w_ij,
      w_ij,k = (z_k / ‖z‖_σ)(z_k / sqrt(1 + 0.1‖z‖²)) for ‖z‖ < 2, z = p_j − p_i;
    * paper: u_i = −0.8 (p_i − p̄_i) − v_i − Σ_{j = i ± 1} (p_i − p_j)/sqrt(1 + 0.1‖p_i − p_j‖²).

    Graph: the fixed ring with self loops, every weight 1 (cached per batch and team size;
    it does not depend on the state). For n = 2 the ring is the single pair 0 ↔ 1.

    Shapes:
        state, goal ``[B, n, 4]``; control ``[B, n, 2]``
    """

    name = "fixed_swapping"
    time_varying = False

    def graph(self, state: Tensor) -> Graph:
        """The ring i ↔ (i ± 1) mod n with self loops, weights 1 (state only gives B, n)."""
        self._check_state(state)
        return ring_graph(state.shape[0], state.shape[1], state.device)

    def _neighbour_pairs(self, state: Tensor) -> tuple[Tensor, Tensor]:
        return ring_pairs(state.shape[0], state.shape[1], state.device)
