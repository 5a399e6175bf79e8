"""The task interface (method §1): double-integrator dynamics and the :class:`Task` base class.

Contents:

* Robot dynamics and its port-Hamiltonian description (method §1): :func:`robot_dynamics`,
  :func:`robot_hamiltonian` and the per-robot matrices ``J_s``, ``R_s``, ``F_s``.
* :class:`Task` — the interface every task implements; :class:`DiskGraphTask` — what the tasks
  over a disk graph share (its graph and neighbourhoods). The communication graphs it builds
  (:class:`~lemurs.tasks.graphs.Graph`, ring and disk graphs) are in :mod:`lemurs.tasks.graphs`;
  what the two swapping tasks share in :mod:`lemurs.tasks.swapping`.
* Distances between robots over trajectories and the metrics of demonstrations live in
  :mod:`lemurs.tasks.distances`.

Conventions: a *state* is ``[batch, robots, 4]`` = (position x, y, velocity x, y), float32;
trajectories are time first, ``[samples, batch, robots, 4]``.
"""

from __future__ import annotations

import math
from typing import Any, Callable, ClassVar

import torch
from torch import Tensor

from .graphs import (
    DENSE_SLOTS_THRESHOLD,
    Graph,
    disk_graph,
    disk_neighbourhoods,
    disk_neighbourhoods_in_slots,
    padded_neighbourhoods,
)

__all__ = [
    "CONTROL_DIM",
    "SIGMA_NORM_EPSILON",
    "STATE_DIM",
    "Task",
    "check_positive_int",
    "robot_dissipation",
    "robot_dynamics",
    "robot_hamiltonian",
    "robot_input_matrix",
    "robot_interconnection",
    "sigma_norm",
    "sigma_norm_of_distance",
]

# ---------------------------------------------------------------------------------------
# Robot dynamics (method §1)
# ---------------------------------------------------------------------------------------

STATE_DIM = 4
CONTROL_DIM = 2
#: ε of the σ-norm used by every expert (method §2.3, §2.4).
SIGMA_NORM_EPSILON = 0.1


def robot_dynamics(state: Tensor, control: Tensor) -> Tensor:
    """Open-loop double integrator of every robot: ṗ = v, v̇ = u (method §1).

    Shapes:
        state: ``[..., robots, 4]`` (position, velocity); control: ``[..., robots, 2]``
        returns: ``[..., robots, 4]``, d state / dt = ``[v, u]``
    """
    return torch.cat([state[..., 2:4], control], dim=-1)


def robot_hamiltonian(state: Tensor) -> Tensor:
    """Open-loop Hamiltonian H_s = Σ_i ½‖v_i‖² (kinetic energy, unit mass; method §1).

    Shapes:
        state: ``[batch, robots, 4]`` → ``[batch]``
    """
    velocity = state[..., 2:4]
    return 0.5 * velocity.pow(2).sum(dim=(-1, -2))


def robot_interconnection(dtype: torch.dtype = torch.float32, device: Any = None) -> Tensor:
    """Per-robot J_s = [[0, I], [−I, 0]] (4 × 4, skew-symmetric)."""
    eye = torch.eye(2, dtype=dtype, device=device)
    zero = torch.zeros(2, 2, dtype=dtype, device=device)
    return torch.cat([torch.cat([zero, eye], 1), torch.cat([-eye, zero], 1)], 0)


def robot_dissipation(dtype: torch.dtype = torch.float32, device: Any = None) -> Tensor:
    """Per-robot R_s = 0 (4 × 4): the double integrator has no damping."""
    return torch.zeros(4, 4, dtype=dtype, device=device)


def robot_input_matrix(dtype: torch.dtype = torch.float32, device: Any = None) -> Tensor:
    """Per-robot F_s = [0; I] (4 × 2): the control enters the velocity rows."""
    return torch.cat([torch.zeros(2, 2, dtype=dtype, device=device), torch.eye(2, dtype=dtype, device=device)], 0)


def sigma_norm(vector: Tensor, epsilon: float = SIGMA_NORM_EPSILON) -> Tensor:
    """σ-norm ‖z‖_σ = (sqrt(1 + ε‖z‖²) − 1)/ε over the last axis (method §2.3).

    **Decision**: computed in the algebraically equal, cancellation-free form
    ‖z‖² / (sqrt(1 + ε‖z‖²) + 1), so float32 stays accurate for nearby robots.

    Shapes:
        vector: ``[..., 2]`` → ``[...]``
    """
    squared = vector.pow(2).sum(-1)
    return squared / (torch.sqrt(1.0 + epsilon * squared) + 1.0)


def sigma_norm_of_distance(distance: float, epsilon: float = SIGMA_NORM_EPSILON) -> float:
    """σ-norm of a scalar distance (for constants such as d_σ and r_σ)."""
    return (math.sqrt(1.0 + epsilon * distance**2) - 1.0) / epsilon


# ---------------------------------------------------------------------------------------
# The Task interface
# ---------------------------------------------------------------------------------------


def check_positive_int(value: Any, what: str) -> int:
    """``value`` if it is a positive integer (not a bool), else a ValueError naming ``what``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{what} must be a positive integer, got {value!r}")
    if value <= 0:
        raise ValueError(f"{what} must be a positive integer, got {value}")
    return value


class Task:
    """A multi-robot task: robots, starts, goals, communication graph and expert (method §2).

    Concrete tasks subclass this and implement :meth:`sample_initial`, :meth:`graph` and
    :meth:`expert_control` (and :meth:`sample_evaluation_initial` when evaluation starts
    differ). Plain Python: nothing here knows about learning.

    Args:
        robots: team size n (≥ 2; swapping tasks need it even).
        variant: which expert, one of :attr:`variants` (``"release"`` by default).
        step: Euler step T of the expert closed loop, seconds (> 0).
        samples: samples K per demonstration (> 0).

    **Decision**: a trajectory of K samples holds the start and K − 1 Euler steps, i.e. it
    spans (K − 1)·T; ``[samples, ...]`` tensors therefore come from
    ``simulate_expert(..., steps=samples - 1)``.

    Attributes:
        name: registry name; num_robots, step, samples, variant: the options;
        time_varying: whether the graph depends on the state; state_dim = 4; control_dim = 2.
        goal_layout: whether the goals form a layout the team rests in (every robot on its own
            goal, zero velocity: swapping). Flocking's goal is the origin for everyone, its
            spacing comes from the pair potential, so it has none. The matched head anchors
            its potential at the goal layout where there is one (method §3.1).
        communication_range: the disk graph's range, ``None`` for a fixed graph (the matched
            head fades its pair terms out before it, so H stays continuous when edges change).
    """

    name: ClassVar[str] = "task"
    variants: ClassVar[tuple[str, ...]] = ("release", "paper")
    time_varying: ClassVar[bool] = False
    goal_layout: ClassVar[bool] = True
    #: Range of a distance-based communication graph (metres); ``None`` for a fixed graph.
    communication_range: ClassVar[float | None] = None
    state_dim: ClassVar[int] = STATE_DIM
    control_dim: ClassVar[int] = CONTROL_DIM

    def __init__(self, robots: int = 4, variant: str = "release", step: float = 0.04, samples: int = 250) -> None:
        if isinstance(robots, bool) or not isinstance(robots, int):
            raise ValueError(f"{self.name}: robots must be an integer ≥ 2, got {robots!r}")
        if robots < 2:
            raise ValueError(f"{self.name}: robots must be at least 2 (a team), got {robots}")
        if isinstance(step, bool) or not isinstance(step, (int, float)) or not math.isfinite(step) or step <= 0:
            raise ValueError(f"{self.name}: step must be a positive number of seconds, got {step!r}")
        check_positive_int(samples, f"{self.name}: samples")
        if not isinstance(variant, str) or variant.strip().lower() not in self.variants:
            raise ValueError(
                f"{self.name}: unknown variant {variant!r}; valid variants: {', '.join(self.variants)}"
            )
        self.num_robots = robots
        self.variant = variant.strip().lower()
        self.step = float(step)
        self.samples = samples

    # -- options ----------------------------------------------------------------------
    @property
    def config(self) -> dict[str, Any]:
        """The options, such that ``create_task(**task.config)`` rebuilds this task."""
        return {
            "name": self.name,
            "robots": self.num_robots,
            "variant": self.variant,
            "step": self.step,
            "samples": self.samples,
        }

    def with_robots(self, robots: int) -> "Task":
        """The same task (same options) for another team size."""
        options = {key: value for key, value in self.config.items() if key != "name"}
        options["robots"] = robots
        return type(self)(**options)

    def __repr__(self) -> str:
        options = ", ".join(f"{key}={value!r}" for key, value in self.config.items() if key != "name")
        return f"{type(self).__name__}({options})"

    # -- robot model (method §1) -----------------------------------------------------------
    @property
    def J_s(self) -> Tensor:
        """Per-robot interconnection [[0, I], [−I, 0]], ``[4, 4]``."""
        return robot_interconnection()

    @property
    def R_s(self) -> Tensor:
        """Per-robot dissipation (zeros), ``[4, 4]``."""
        return robot_dissipation()

    @property
    def F_s(self) -> Tensor:
        """Per-robot input matrix [0; I], ``[4, 2]``."""
        return robot_input_matrix()

    def H_s(self, state: Tensor) -> Tensor:
        """Open-loop Hamiltonian Σ_i ½‖v_i‖², ``[B, n, 4] → [B]``."""
        return robot_hamiltonian(state)

    def robot_dynamics(self, state: Tensor, control: Tensor) -> Tensor:
        """ṗ = v, v̇ = u; ``[B, n, 4], [B, n, 2] → [B, n, 4]``."""
        return robot_dynamics(state, control)

    # -- starts, graph, expert (implemented by the tasks) ---------------------------------
    def sample_initial(self, batch: int, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Training starts and goals.

        Shapes:
            returns ``(state, goal)``, each ``[batch, robots, 4]`` float32; goal = [p̄, 0, 0]
        """
        raise NotImplementedError

    def sample_evaluation_initial(
        self, batch: int, generator: torch.Generator | None = None
    ) -> tuple[Tensor, Tensor]:
        """Evaluation starts and goals (the training distribution unless a task says otherwise)."""
        return self.sample_initial(batch, generator)

    def graph(self, state: Tensor) -> Graph:
        """Communication graph of every team in ``state`` ``[B, n, 4]`` (see :class:`Graph`)."""
        raise NotImplementedError

    def neighbourhoods(self, state: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """The one-hop neighbourhoods of :meth:`graph` as padded slots (member, mask, weight
        ``[B·n, S]``, self first; :func:`~lemurs.tasks.graphs.padded_neighbourhoods`). Disk-graph
        tasks build them without the edge list for small teams."""
        return padded_neighbourhoods(self.graph(state))

    def neighbourhoods_in_slots(self, state: Tensor, slots: int) -> tuple[Tensor, Tensor, Tensor, Tensor] | None:
        """:meth:`neighbourhoods` in exactly ``slots`` slots (the rest padding) and the slots
        they need, in operations whose shapes ``slots`` fixes, or ``None`` where this task (at
        this team size) builds them eagerly only (the default). A compiled time-varying rollout
        without gradients builds them inside its graph, and again wider where ``slots`` fell short
        (:mod:`lemurs.compiled`). Disk-graph tasks: teams of up to 256 robots
        (:func:`~lemurs.tasks.graphs.disk_neighbourhoods_in_slots`).

        Shapes:
            state: ``[B, n, 4]`` → member, mask, weight ``[B·n, slots]``; needed ``[]`` (long)
        """
        return None

    def edge_weight(self, distance: Tensor) -> Tensor:
        """The weighted adjacency ``A_ij`` of an edge of length ``distance`` (``[E] → [E]``).

        Fixed graphs weigh every edge 1; distance-based graphs override this with the weight
        their :meth:`graph` uses, so that learned energies see ``A_ij`` as the function of the
        positions it is (the head differentiates through it).
        """
        return torch.ones_like(distance)

    def expert_control(self, state: Tensor, goal: Tensor) -> Tensor:
        """The expert's control. Shapes: ``[B, n, 4], [B, n, 4] → [B, n, 2]``."""
        raise NotImplementedError

    def reference_control(self, state: Tensor, goal: Tensor) -> Tensor:
        """The task's no-interaction reference: the expert with its interaction terms removed,
        what robots that ignore each other would do. The interaction ratio of an evaluation
        (method §4) compares a policy's tracking of the expert with this controller's.

        Shapes:
            state, goal: ``[B, n, 4]`` → ``[B, n, 2]``
        """
        raise NotImplementedError(f"task {self.name!r} declares no reference_control")

    def _check_state(self, state: Tensor, what: str = "state") -> None:
        if state.dim() != 3 or state.shape[-1] != STATE_DIM:
            raise ValueError(f"{self.name}: {what} must be [batch, robots, 4], got {list(state.shape)}")

    def simulate_expert(
        self,
        state: Tensor,
        goal: Tensor,
        steps: int,
        progress: bool | str = False,
        control: Callable[[Tensor, Tensor], Tensor] | None = None,
    ) -> Tensor:
        """Euler integration of the expert closed loop with the task's step T (or of the loop
        closed by ``control(state, goal) → [B, n, 2]`` in place of :meth:`expert_control`).

        x_{k+1} = x_k + T · [v_k, u(x_k)], the graph recomputed from x_k at every step
        (time-varying tasks; the ring is cached). Vectorised over teams and robots.

        Args:
            state: start ``[B, n, 4]``; goal: ``[B, n, 4]``; steps: number of Euler steps.
            progress: show a tqdm bar (a string is used as its description).

        Shapes:
            returns ``[steps + 1, B, n, 4]`` (the start first)
        """
        self._check_state(state)
        self._check_state(goal, "goal")
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
            raise ValueError(f"{self.name}: steps must be a non-negative integer, got {steps!r}")
        trajectory = state.new_empty((steps + 1, *state.shape))
        trajectory[0] = state
        current = state
        iterator: Any = range(steps)
        if progress:
            from tqdm.auto import tqdm

            iterator = tqdm(iterator, desc=progress if isinstance(progress, str) else self.name, delay=0.5, leave=False)
        controller = self.expert_control if control is None else control
        for index in iterator:
            current = current + self.step * robot_dynamics(current, controller(current, goal))
            trajectory[index + 1] = current
        return trajectory


class DiskGraphTask(Task):
    """A task whose graph is the disk graph of :attr:`communication_range` weighted by
    :meth:`~Task.edge_weight` (time-varying swapping, flocking): ``S_i = {j : ‖p_i − p_j‖ < range}``.

    Subclasses set ``communication_range`` and ``edge_weight``; this gives :meth:`graph` and the
    padded neighbourhoods, straight from the distances for teams of up to 64 robots (and in
    given slots for teams of up to 256 robots, for compiled rollouts).
    """

    time_varying = True

    def graph(self, state: Tensor) -> Graph:
        """The disk graph of the current positions, weighted by :meth:`~Task.edge_weight`."""
        self._check_state(state)
        return disk_graph(state[..., :2], self.communication_range, self.edge_weight)

    def neighbourhoods(self, state: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """The disk neighbourhoods of :meth:`graph`, padded (:func:`~lemurs.tasks.graphs.disk_neighbourhoods`)."""
        self._check_state(state)
        return disk_neighbourhoods(state[..., :2], self.communication_range, self.edge_weight)

    def neighbourhoods_in_slots(self, state: Tensor, slots: int) -> tuple[Tensor, Tensor, Tensor, Tensor] | None:
        """:meth:`neighbourhoods` in ``slots`` slots for teams of up to 256 robots (dense over the
        team; :func:`~lemurs.tasks.graphs.disk_neighbourhoods_in_slots`), else ``None``."""
        if state.shape[1] > DENSE_SLOTS_THRESHOLD:
            return None
        return disk_neighbourhoods_in_slots(state[..., :2], self.communication_range, self.edge_weight, slots)
