"""Flocking (method §2.3): Olfati-Saber's (2006) algorithm, the flock gathering at the origin."""

from __future__ import annotations

import math
from typing import Any, ClassVar

import torch
from torch import Tensor

from .base import DiskGraphTask, check_positive_int, sigma_norm_of_distance
from .graphs import disk_pairs
from .registry import register_task


@register_task("flocking")
class FlockingTask(DiskGraphTask):
    """Olfati-Saber flocking with a navigational term towards the origin (method §2.3, §2.4).

    With ε = 0.1, the σ-norm ‖z‖_σ = (sqrt(1 + ε‖z‖²) − 1)/ε, d = 1, r = 1.2,
    d_σ = ‖d‖_σ, r_σ = ‖r‖_σ, the bump ρ_h(s) = 1 on [0, h), ½(1 + cos(π (s − h)/(1 − h))) on
    [h, 1], 0 beyond (h = 0.2), φ(s) = ½[(a + b) σ₁(s + c) + (a − b)] with σ₁(s) = s/sqrt(1 + s²),
    a = b = 5, c = |a − b|/sqrt(4ab) = 0, and φ_α(s) = ρ_h(s/r_σ) φ(s − d_σ)::

        u_i = Σ_{j ∈ N_i} φ_α(‖p_j − p_i‖_σ) n_ij + Σ_{j ∈ N_i} a_ij (v_j − v_i) − c1 p_i − c2 v_i

    with n_ij = (p_j − p_i)/sqrt(1 + ε‖p_j − p_i‖²), a_ij = ρ_h(‖p_j − p_i‖_σ / r_σ),
    N_i = {j ≠ i : ‖p_j − p_i‖ < r}, c1 = 0.4, c2 = 0.8. Goal: the origin at rest.

    Graph: the disk graph of range r with the bump weights a_ij; the self loop gets
    ρ_h(0) = 1.

    Starts: positions U[0, 4)² per robot, velocities 0. Evaluation starts (the release,
    method §2.4): positions N(0, 0.5²) per coordinate, velocities 0.

    **Decision**: ``evaluation_spread`` chooses how those starts grow with the team.
    ``release`` (default) keeps N(0, 0.5²) at every n, so every robot of a large team starts
    within a metre or two of the others (at 1 024 robots a robot has ~770 neighbours within
    r) — a crush, not a flock. ``density`` keeps the release's 4-robot density instead:
    N(0, σ²) with σ = 0.5·sqrt(n / 4), about 6 neighbours per robot at every n: a scale test
    for teams of hundreds (at 1 024 robots the expert's own flock still packs and bursts).

    **Decision**: ``variant`` is accepted for a uniform interface; ``release`` and ``paper``
    give the same expert (the release implements the paper's flocking law).

    Shapes:
        state, goal ``[B, n, 4]``; control ``[B, n, 2]``
    """

    name = "flocking"
    time_varying = True
    goal_layout = False  # goal: the origin for every robot; spacing from the pair potential
    variants: ClassVar[tuple[str, ...]] = ("release", "paper")
    epsilon: ClassVar[float] = 0.1
    desired_distance: ClassVar[float] = 1.0  # d
    communication_range: ClassVar[float] = 1.2  # r
    bump_h: ClassVar[float] = 0.2
    gain_a: ClassVar[float] = 5.0
    gain_b: ClassVar[float] = 5.0
    position_gain: ClassVar[float] = 0.4  # c1
    velocity_gain: ClassVar[float] = 0.8  # c2
    start_side: ClassVar[float] = 4.0
    evaluation_std: ClassVar[float] = 0.5
    evaluation_spreads: ClassVar[tuple[str, ...]] = ("release", "density")
    #: the team size whose density ``evaluation_spread="density"`` keeps
    density_reference_robots: ClassVar[int] = 4

    desired_sigma: ClassVar[float] = sigma_norm_of_distance(1.0, 0.1)  # d_σ
    range_sigma: ClassVar[float] = sigma_norm_of_distance(1.2, 0.1)  # r_σ

    def __init__(
        self,
        robots: int = 4,
        variant: str = "release",
        step: float = 0.04,
        samples: int = 250,
        evaluation_spread: str = "release",
    ) -> None:
        super().__init__(robots=robots, variant=variant, step=step, samples=samples)
        spread = evaluation_spread.strip().lower() if isinstance(evaluation_spread, str) else evaluation_spread
        if spread not in self.evaluation_spreads:
            raise ValueError(
                f"{self.name}: unknown evaluation_spread {evaluation_spread!r}; "
                f"valid choices: {', '.join(self.evaluation_spreads)}"
            )
        self.evaluation_spread = spread

    @property
    def config(self) -> dict[str, Any]:
        """The base options and ``evaluation_spread``."""
        return {**super().config, "evaluation_spread": self.evaluation_spread}

    @property
    def evaluation_start_std(self) -> float:
        """σ of the evaluation start positions: 0.5, or 0.5·sqrt(n / 4) with ``density``."""
        if self.evaluation_spread == "density":
            return self.evaluation_std * math.sqrt(self.num_robots / self.density_reference_robots)
        return self.evaluation_std

    # -- the pieces of the law ----------------------------------------------------------
    def bump(self, s: Tensor) -> Tensor:
        """ρ_h(s): 1 on [0, h), ½(1 + cos(π (s − h)/(1 − h))) on [h, 1], 0 beyond."""
        h = self.bump_h
        middle = 0.5 * (1.0 + torch.cos(math.pi * (s - h) / (1.0 - h)))
        return torch.where(s < h, torch.ones_like(s), torch.where(s <= 1.0, middle, torch.zeros_like(s)))

    def phi(self, s: Tensor) -> Tensor:
        """φ(s) = ½[(a + b) σ₁(s + c) + (a − b)], σ₁(s) = s/sqrt(1 + s²)."""
        a, b = self.gain_a, self.gain_b
        c = abs(a - b) / math.sqrt(4.0 * a * b)
        shifted = s + c
        return 0.5 * ((a + b) * shifted / torch.sqrt(1.0 + shifted * shifted) + (a - b))

    def phi_alpha(self, s: Tensor) -> Tensor:
        """φ_α(s) = ρ_h(s / r_σ) φ(s − d_σ)."""
        return self.bump(s / self.range_sigma) * self.phi(s - self.desired_sigma)

    def edge_weight(self, distance: Tensor) -> Tensor:
        """a_ij = ρ_h(‖d‖_σ / r_σ) of a distance d (``[E] → [E]``)."""
        squared = distance * distance
        norm_sigma = squared / (torch.sqrt(1.0 + self.epsilon * squared) + 1.0)
        return self.bump(norm_sigma / self.range_sigma)

    # -- the Task interface ----------------------------------------------------------
    def sample_initial(self, batch: int, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Positions U[0, 4)² per robot, velocities 0; goal the origin (``[batch, n, 4]`` each)."""
        check_positive_int(batch, f"{self.name}: batch")
        state = torch.zeros(batch, self.num_robots, 4)
        state[..., :2] = self.start_side * torch.rand(batch, self.num_robots, 2, generator=generator)
        return state, torch.zeros(batch, self.num_robots, 4)

    def sample_evaluation_initial(
        self, batch: int, generator: torch.Generator | None = None
    ) -> tuple[Tensor, Tensor]:
        """Positions N(0, σ²) per coordinate, velocities 0; σ = :attr:`evaluation_start_std`
        (0.5, the release's evaluation starts, unless ``evaluation_spread="density"``)."""
        check_positive_int(batch, f"{self.name}: batch")
        state = torch.zeros(batch, self.num_robots, 4)
        state[..., :2] = self.evaluation_start_std * torch.randn(batch, self.num_robots, 2, generator=generator)
        return state, torch.zeros(batch, self.num_robots, 4)

    def reference_control(self, state: Tensor, goal: Tensor) -> Tensor:
        """The no-interaction reference: the law's navigational term alone,
        ``−c1 (p_i − p̄_i) − c2 (v_i − v̄_i)`` (no neighbour terms).

        Shapes:
            state, goal: ``[B, n, 4]`` → ``[B, n, 2]``
        """
        self._check_state(state)
        self._check_state(goal, "goal")
        return -self.position_gain * (state[..., :2] - goal[..., :2]) - self.velocity_gain * (state[..., 2:] - goal[..., 2:])

    def expert_control(self, state: Tensor, goal: Tensor) -> Tensor:
        """Olfati-Saber's law (class docstring), summed over the non-self disk edges.

        Each undirected edge (a, b) is evaluated once and scattered with ``index_add_`` to
        both ends: the interaction term is antisymmetric (ego b gets minus ego a's term).

        ``goal`` is the origin for this task; the navigational term uses p_i − p̄_i and
        v_i − v̄_i, which is −c1 p_i − c2 v_i for the origin goal.

        Shapes:
            state, goal: ``[B, n, 4]`` → ``[B, n, 2]``
        """
        self._check_state(state)
        batch, robots, _ = state.shape
        position, velocity = state[..., :2], state[..., 2:]
        control = self.reference_control(state, goal)
        first, second, _ = disk_pairs(
            position, self.communication_range, both_directions=False, self_loops=False, sort=False
        )
        flat_position = position.reshape(-1, 2)
        flat_velocity = velocity.reshape(-1, 2)
        offset = flat_position.index_select(0, second) - flat_position.index_select(0, first)  # z = p_b - p_a
        squared = offset.pow(2).sum(-1, keepdim=True)
        root = torch.sqrt(1.0 + self.epsilon * squared)
        norm_sigma = squared / (root + 1.0)  # ‖z‖_σ, cancellation-free
        adjacency = self.bump(norm_sigma / self.range_sigma)  # a_ab = a_ba
        gradient = adjacency * self.phi(norm_sigma - self.desired_sigma) * offset / root  # φ_α(‖z‖_σ) n_ab
        consensus = adjacency * (flat_velocity.index_select(0, second) - flat_velocity.index_select(0, first))
        term = gradient + consensus  # the term of ego a; ego b gets its negative (n_ba = −n_ab)
        interaction = torch.zeros(batch * robots, 2, dtype=state.dtype, device=state.device)
        interaction.index_add_(0, first, term)
        interaction.index_add_(0, second, -term)
        return control + interaction.reshape(batch, robots, 2)
