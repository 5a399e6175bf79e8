"""What the two swapping tasks share (method §2.1, §2.4): the start / goal layout and the experts."""

from __future__ import annotations

from typing import ClassVar

import torch
from torch import Tensor

from .base import SIGMA_NORM_EPSILON, Task, check_positive_int
from .graphs import neighbour_edges

__all__ = ["SWAPPING_COLUMN_X", "SWAPPING_SPACING", "SwappingTask", "swapping_layout"]

# ---------------------------------------------------------------------------------------
# Start / goal layout of the swapping tasks (method §2.1)
# ---------------------------------------------------------------------------------------

#: Column half-width and spacing of the swapping layout, in metres.
SWAPPING_COLUMN_X = 3.0
SWAPPING_SPACING = 3.0


def swapping_layout(robots: int) -> tuple[Tensor, Tensor]:
    """Noise-free start and goal slots of the swapping tasks (method §2.1).

    Two columns at x = +3 and x = −3, n/2 robots each, 3 m apart in y and centred on 0.
    Robots 0 … n/2 − 1 fill the right column from bottom to top, robots n/2 … n − 1 the left
    column from top to bottom, so the ring i ↔ i ± 1 runs around the two columns. Each
    robot's goal is the diagonally opposite slot: (±3, y) → (∓3, −y), which is the start
    slot of robot (i + n/2) mod n.

    **Decision**: exact 3 m spacing for every even n (the release's y-range
    ±(3(⌊n/4⌋ − 1) + 1.5) equals it only when 4 divides n).

    Shapes:
        returns ``(start, goal)``, each ``[robots, 2]`` (x, y)
    """
    half = robots // 2
    height = SWAPPING_SPACING * (torch.arange(half, dtype=torch.float32) - (half - 1) / 2.0)
    right = torch.stack([torch.full((half,), SWAPPING_COLUMN_X), height], -1)  # bottom → top
    left = torch.stack([torch.full((half,), -SWAPPING_COLUMN_X), height.flip(0)], -1)  # top → bottom
    start = torch.cat([right, left], 0)
    goal = torch.stack([-start[:, 0], -start[:, 1]], -1)
    return start, goal


class SwappingTask(Task):
    """What the two swapping tasks share: starts, goals and the two experts (method §2.1, §2.4).

    Starts and goals: :func:`swapping_layout` plus independent U[0, 1) noise on every start
    and goal coordinate; velocities start at 0. Goal state x̄_i = [p̄_i, 0, 0].

    Experts (c1 = 0.8, c2 = 1.0, ε = σ = 0.1, z = p_j − p_i, sum over the graph's non-self
    edges, unweighted):

    * ``release`` (default; the expert that generated the paper's data, method §2.4)::

          u_i = −c1 (p_i − p̄_i) − c2 v_i + Σ_j w_ij,
          w_ij,k = (z_k / ‖z‖_σ) · (z_k / sqrt(1 + ε‖z‖²))   if ‖z‖ < 2 m, else 0

      an elementwise product, so every component of w_ij is ≥ 0. It reaches the goals (no
      pair is within 2 m at the goal layout). Two coincident robots give 0/0 = NaN; such
      trajectories are redrawn by the dataset generator.

    * ``paper`` (the printed equation, kept exactly as printed)::

          u_i = −c1 (p_i − p̄_i) − c2 v_i − Σ_j (p_i − p_j) / sqrt(1 + σ‖p_i − p_j‖²)

      **Decision**: the paper writes −c1 p_i with the goal at the origin; with per-robot
      goals the position term is the offset to the goal. As printed the sum *attracts*
      neighbours: robots end on average about 2.3 m short of their goals and come within
      millimetres of each other. Evaluate learned policies against this expert's own
      metrics, not against "reaches the goal".
    """

    variants: ClassVar[tuple[str, ...]] = ("release", "paper")
    position_gain: ClassVar[float] = 0.8  # c1
    velocity_gain: ClassVar[float] = 1.0  # c2
    epsilon: ClassVar[float] = SIGMA_NORM_EPSILON  # ε (release) = σ (paper)
    repulsion_range: ClassVar[float] = 2.0  # release: interaction only for ‖z‖ < 2 m

    def __init__(self, robots: int = 4, variant: str = "release", step: float = 0.04, samples: int = 250) -> None:
        if not isinstance(robots, bool) and isinstance(robots, int) and robots >= 2 and robots % 2:
            raise ValueError(
                f"{self.name}: robots must be even (two columns of n/2 robots), got {robots}"
            )
        super().__init__(robots=robots, variant=variant, step=step, samples=samples)
        start, goal = swapping_layout(robots)
        self._start_slots = start
        self._goal_slots = goal

    def sample_initial(self, batch: int, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Starts and goals of method §2.1: the layout slots + U[0, 1) noise per coordinate.

        Shapes:
            returns ``(state, goal)``, each ``[batch, robots, 4]``; velocities 0
        """
        check_positive_int(batch, f"{self.name}: batch")
        n = self.num_robots
        start_noise = torch.rand(batch, n, 2, generator=generator)
        goal_noise = torch.rand(batch, n, 2, generator=generator)
        state = torch.zeros(batch, n, 4)
        goal = torch.zeros(batch, n, 4)
        state[..., :2] = self._start_slots + start_noise
        goal[..., :2] = self._goal_slots + goal_noise
        return state, goal

    def _neighbour_pairs(self, state: Tensor) -> tuple[Tensor, Tensor]:
        """Each undirected non-self edge of the graph once, as (lower, higher) node ids."""
        source, target = neighbour_edges(self.graph(state))
        keep = source < target
        return source[keep], target[keep]

    def goal_control(self, state: Tensor, goal: Tensor) -> Tensor:
        """The experts' spring and damper, ``−c1 (p_i − p̄_i) − c2 v_i``: the gradient of a
        potential plus velocity damping, the matched head's form (method §3.1).

        Shapes:
            state, goal: ``[B, n, 4]`` → ``[B, n, 2]``
        """
        self._check_state(state)
        self._check_state(goal, "goal")
        return -self.position_gain * (state[..., :2] - goal[..., :2]) - self.velocity_gain * state[..., 2:]

    def pair_control(self, state: Tensor) -> Tensor:
        """The experts' pair term ``Σ_j w_ij`` (``release``) or ``Σ_j z_ij / sqrt(1 + σ‖z‖²)``
        (``paper``), over the graph's non-self edges (equations in the class docstring).

        Vectorised over an edge list: each undirected non-self edge (a, b) is evaluated once
        with z = p_b − p_a and scattered with ``index_add_`` to both ends — the release term
        is symmetric in z (w_ab = w_ba: both robots are pushed the same way, which no pair
        potential does), the paper term antisymmetric (the gradient of Σ 10 sqrt(1 + σ‖z‖²)).

        Shapes:
            state: ``[B, n, 4]`` → ``[B, n, 2]``
        """
        self._check_state(state)
        batch, robots, _ = state.shape
        position = state[..., :2]
        first, second = self._neighbour_pairs(state)
        flat_position = position.reshape(-1, 2)
        offset = flat_position.index_select(0, second) - flat_position.index_select(0, first)  # z, [E, 2]
        squared = offset.pow(2).sum(-1, keepdim=True)
        root = torch.sqrt(1.0 + self.epsilon * squared)
        interaction = torch.zeros(batch * robots, 2, dtype=state.dtype, device=state.device)
        if self.variant == "release":
            norm_sigma = squared / (root + 1.0)  # ‖z‖_σ, cancellation-free
            term = (offset / norm_sigma) * (offset / root)
            term = torch.where(squared < self.repulsion_range**2, term, torch.zeros_like(term))
            interaction.index_add_(0, first, term)
            interaction.index_add_(0, second, term)
        else:  # paper: -(p_i - p_j)/sqrt(1 + σ‖p_i - p_j‖²) = z_ij / sqrt(1 + σ‖z‖²), z_ij = p_j - p_i
            term = offset / root
            interaction.index_add_(0, first, term)
            interaction.index_add_(0, second, -term)
        return interaction.reshape(batch, robots, 2)

    def reference_control(self, state: Tensor, goal: Tensor) -> Tensor:
        """The no-interaction reference: the expert without its pair term, :meth:`goal_control`."""
        return self.goal_control(state, goal)

    def expert_control(self, state: Tensor, goal: Tensor) -> Tensor:
        """The ``release`` or ``paper`` swapping expert: :meth:`goal_control` + :meth:`pair_control`.

        Shapes:
            state, goal: ``[B, n, 4]`` → ``[B, n, 2]``
        """
        return self.goal_control(state, goal) + self.pair_control(state)
