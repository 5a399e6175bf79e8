"""Metrics of closed-loop rollouts: learned policy against expert (method §4, "Evaluation").

Every function works on a batch of trials at once, time first, and returns one value per
trial; :func:`summarise` turns those into mean ± std. Nothing here is O(n²) in memory over a
whole trajectory: the pairwise metrics run over chunks of teams and time steps of bounded
size.

Conventions:

* a trajectory is ``[samples, trials, robots, 4]`` (position x, y, velocity x, y), its first
  sample the start, as returned by ``policy.rollout`` and ``task.simulate_expert``;
* a goal is ``[trials, robots, 4]`` (goal position, zero velocity); flocking's goal is the
  origin at rest for every robot.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import torch
from torch import Tensor

from lemurs.tasks.distances import closest_approach, trajectory_loss

#: Default distance (m) below which two robots count as a close pair ("collision").
#: The robots are points; 0.1 m is a safety margin of the order of a small robot's radius.
DEFAULT_COLLISION_DISTANCE = 0.1
#: Default tolerance (m) of :func:`goal_reached`.
DEFAULT_GOAL_TOLERANCE = 0.2
#: Default relative tolerance of :func:`energy_nonincreasing_fraction` (float32 round-off).
DEFAULT_ENERGY_TOLERANCE = 1e-5
#: Pairwise distances held at once by :func:`proximity` (about 16 MiB of float32).
DEFAULT_MAX_ELEMENTS = 1 << 22
GOAL_REFERENCES = ("auto", "robot", "centroid")


def _check_trajectory(trajectory: Tensor, name: str = "trajectory") -> None:
    if trajectory.dim() != 4 or trajectory.shape[-1] != 4:
        raise ValueError(f"{name} must be [samples, trials, robots, 4], got {list(trajectory.shape)}")


def _check_goal(trajectory: Tensor, goal: Tensor) -> None:
    if goal.shape != trajectory.shape[1:]:
        raise ValueError(
            f"goal must be [trials, robots, 4] = {list(trajectory.shape[1:])}, got {list(goal.shape)}"
        )


def shared_goal(goal: Tensor) -> bool:
    """Whether every robot of every team has the same goal position (a team goal, as in flocking)."""
    positions = goal[..., :2]
    return bool(torch.all(positions == positions[:, :1]))


def resolve_goal_reference(goal_reference: str, goal: Tensor) -> str:
    """``"robot"`` or ``"centroid"`` for ``goal_reference`` in :data:`GOAL_REFERENCES`.

    ``"auto"`` picks ``"centroid"`` when all robots of a team share one goal position
    (flocking: the origin; robots that keep their spacing cannot all sit on it) and
    ``"robot"`` otherwise (swapping: one goal slot per robot).
    """
    if goal_reference not in GOAL_REFERENCES:
        raise ValueError(f"unknown goal reference {goal_reference!r}; valid choices: {', '.join(GOAL_REFERENCES)}")
    if goal_reference == "auto":
        return "centroid" if shared_goal(goal) else "robot"
    return goal_reference


def goal_reached(trajectory: Tensor, goal: Tensor, tolerance: float = DEFAULT_GOAL_TOLERANCE, reference: str = "robot") -> Tensor:
    """Whether a trial ends at its goal, per trial.

    * ``reference="robot"``: every robot ends within ``tolerance`` of its own goal,
      ``max_i ‖p_i(K) − p̄_i‖ ≤ tolerance``;
    * ``reference="centroid"``: the team's centroid ends within ``tolerance`` of the goals'
      centroid, ``‖mean_i p_i(K) − mean_i p̄_i‖ ≤ tolerance`` (a shared goal such as
      flocking's origin).

    A trial with a non-finite final state has not reached its goal.

    Shapes:
        trajectory: ``[samples, trials, robots, 4]``; goal: ``[trials, robots, 4]``; output: ``[trials]`` bool
    """
    _check_trajectory(trajectory)
    _check_goal(trajectory, goal)
    if not (isinstance(tolerance, (int, float)) and tolerance >= 0):
        raise ValueError(f"goal tolerance must be a non-negative number of metres, got {tolerance!r}")
    final = trajectory[-1, ..., :2]
    if reference == "robot":
        distance = torch.linalg.vector_norm(final - goal[..., :2], dim=-1).amax(dim=-1)
    elif reference == "centroid":
        distance = torch.linalg.vector_norm(final.mean(dim=1) - goal[..., :2].mean(dim=1), dim=-1)
    else:
        raise ValueError(f"unknown goal reference {reference!r}; valid choices: robot, centroid")
    return distance <= tolerance  # NaN compares False


def proximity(
    trajectory: Tensor,
    collision_distance: float = DEFAULT_COLLISION_DISTANCE,
    max_elements: int = DEFAULT_MAX_ELEMENTS,
) -> tuple[Tensor, Tensor]:
    """Minimum inter-robot distance and number of close pairs over a rollout, per trial.

    * minimum distance: ``min_{t, i ≠ j} ‖p_i(t) − p_j(t)‖`` over every sample;
    * close pairs: the number of unordered pairs ``{i, j}`` that come closer than
      ``collision_distance`` (strictly) at least once during the rollout (a pair that
      approaches twice counts once).

    The one implementation is :func:`lemurs.tasks.distances.closest_approach` (its minimum
    is the dataset metadata's :func:`~lemurs.tasks.distances.min_inter_robot_distance`): pair
    distances are formed for chunks of trials and time steps holding about ``max_elements``
    of them, so memory stays bounded for any horizon and team size. A trial with a NaN
    position gets a NaN minimum.

    Shapes:
        trajectory: ``[samples, trials, robots, 4]``; output: ``([trials], [trials] long)``
    """
    _check_trajectory(trajectory)
    if not (isinstance(collision_distance, (int, float)) and collision_distance >= 0):
        raise ValueError(f"collision distance must be a non-negative number of metres, got {collision_distance!r}")
    return closest_approach(trajectory, float(collision_distance), max_elements)


def energy_nonincreasing_fraction(energy: Tensor, tolerance: float = DEFAULT_ENERGY_TOLERANCE) -> Tensor:
    """Fraction of the rollout's steps along which the learned energy ``H`` does not increase.

    Step ``t → t + 1`` counts as non-increasing when ``H(t+1) − H(t) ≤ tolerance · |H(t)|``
    (a relative allowance for float32 round-off; 0 demands exact monotonicity). With the
    matched head the executed loop is the passive flow, ``dH/dt = −vᵀ R_vv v ≤ 0`` in continuous
    time, and only the Euler step can make H rise (method §3.1); with the paper's head
    ``dH/dt ≤ 0`` holds along the desired flow only, and the matching residual lets H rise
    along what the robots execute, which this shows.
    A non-finite energy counts as an increase.

    Shapes:
        energy: ``[samples, trials]``; output: ``[trials]`` (NaN for fewer than 2 samples)
    """
    if energy.dim() != 2:
        raise ValueError(f"energy must be [samples, trials], got {list(energy.shape)}")
    if energy.shape[0] < 2:
        return energy.new_full((energy.shape[1],), float("nan"))
    if not tolerance >= 0:
        raise ValueError(f"energy tolerance must be non-negative, got {tolerance!r}")
    change = energy[1:] - energy[:-1]
    nonincreasing = change <= tolerance * energy[:-1].abs()
    return nonincreasing.to(energy.dtype).mean(dim=0)


def along_trajectory(
    function: Callable[[Tensor, Tensor], Tensor],
    trajectory: Tensor,
    goal: Tensor,
    max_states: int = 1 << 14,
) -> Tensor:
    """Apply ``function(state [B', n, 4], goal [B', n, 4]) -> [B', ...]`` to every sample.

    The samples are stacked into the batch axis in chunks of about ``max_states`` robot
    states, so a policy evaluates a whole rollout in a few batched calls.

    Shapes:
        trajectory: ``[samples, trials, robots, 4]``; goal: ``[trials, robots, 4]``
        output: ``[samples, trials, ...]``
    """
    _check_trajectory(trajectory)
    _check_goal(trajectory, goal)
    samples, trials, robots, _ = trajectory.shape
    chunk = max(1, max_states // max(1, trials * robots))
    outputs = []
    for t0 in range(0, samples, chunk):
        part = trajectory[t0 : t0 + chunk]
        steps = part.shape[0]
        flat = part.reshape(steps * trials, robots, 4)
        goals = goal.unsqueeze(0).expand(steps, -1, -1, -1).reshape(steps * trials, robots, 4)
        value = function(flat, goals)
        outputs.append(value.reshape(steps, trials, *value.shape[1:]))
    return torch.cat(outputs)


def _finite_batches(function: Callable[[Tensor, Tensor], Tensor], width: int) -> Callable[[Tensor, Tensor], Tensor]:
    """``function`` applied to the finite states of a batch only; NaN rows for the others."""

    def wrapped(state: Tensor, goals: Tensor) -> Tensor:
        finite = torch.isfinite(state).all(dim=(1, 2))
        result = state.new_full((state.shape[0], width), float("nan"))
        if bool(finite.any()):
            result[finite] = function(state[finite], goals[finite]).reshape(int(finite.sum()), width).to(result.dtype)
        return result

    return wrapped


def policy_energy(policy: Any, trajectory: Tensor, goal: Tensor, max_states: int = 1 << 12) -> Tensor:
    """The learned energy ``H_θ(x(t))`` (``policy.energy``) at every sample of a rollout.

    Samples are batched in chunks of about ``max_states`` robot states. A chunk is padded to
    its most crowded neighbourhood, so on time-varying graphs small chunks are cheaper.
    Non-finite states give NaN.

    Shapes:
        trajectory: ``[samples, trials, robots, 4]``; goal: ``[trials, robots, 4]``; output: ``[samples, trials]``
    """
    with torch.no_grad():
        values = along_trajectory(_finite_batches(policy.energy, 1), trajectory, goal, max_states)
    return values[..., 0]


def strided_samples(samples: int, stride: int) -> Tensor:
    """Every ``stride``-th sample index and the last one, ``[S]``."""
    if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
        raise ValueError(f"stride must be a positive integer, got {stride!r}")
    index = torch.arange(0, samples, stride)
    if samples and int(index[-1]) != samples - 1:
        index = torch.cat([index, torch.tensor([samples - 1])])
    return index


def policy_matching_error(
    policy: Any, trajectory: Tensor, goal: Tensor, stride: int = 1, max_states: int = 1
) -> tuple[Tensor, Tensor]:
    """The matching-condition residual ``‖[(J − R)∇H]_p − v‖`` (``policy.matching_error``) along a rollout.

    Evaluated at every ``stride``-th sample and at the last one (each evaluation needs ∇H,
    as much work as a rollout step). Zero where the executed dynamics ``ṗ = v, v̇ = u``
    equal the passive desired flow (method §3). Non-finite states give NaN. By default one
    sample (all trials) per call, as in the rollout: a chunk of samples is padded to its most
    crowded neighbourhood, and the attention's cost grows with the square of that size.

    Shapes:
        trajectory: ``[samples, trials, robots, 4]``; goal: ``[trials, robots, 4]``
        output: sample indices ``[S]`` and residuals ``[S, trials, robots]``
    """
    index = strided_samples(trajectory.shape[0], stride)
    with torch.no_grad():
        values = along_trajectory(_finite_batches(policy.matching_error, trajectory.shape[2]), trajectory[index], goal, max_states)
    return index, values


def executed_energy_rate(policy: Any, state: Tensor, goal: Tensor) -> Tensor:
    """``dH_θ/dt = ∇H_θ · ẋ`` along what the robots execute, ``ẋ = [v, u]``, and its scale
    ``Σ_i |∂H_θ/∂x_i · ẋ_i|`` (the size of the terms that cancel), per team.

    With the matched head this is ``−vᵀ R_vv v ≤ 0`` (method §3.1) in continuous time; with the
    paper's head the matching residual makes it any sign.

    Shapes:
        state, goal: ``[B, n, 4]``; output: ``[B, 2]`` (rate, scale)
    """
    evaluation = policy.evaluate(state, goal)
    executed = torch.cat([state[..., 2:], evaluation.flow[..., 2:]], dim=-1)
    terms = (evaluation.gradient * executed).reshape(state.shape[0], -1)
    return torch.stack([terms.sum(-1), terms.abs().sum(-1)], dim=-1)


def policy_energy_rate(policy: Any, trajectory: Tensor, goal: Tensor, stride: int = 1, max_states: int = 1) -> Tensor:
    """:func:`executed_energy_rate` at every ``stride``-th sample (and the last) of a rollout
    (the samples of :func:`policy_matching_error`); NaN for non-finite states.

    Shapes:
        trajectory: ``[samples, trials, robots, 4]``; goal: ``[trials, robots, 4]``; output: ``[S, trials, 2]``
    """
    index = strided_samples(trajectory.shape[0], stride)
    with torch.no_grad():
        rate = _finite_batches(lambda state, goals: executed_energy_rate(policy, state, goals), 2)
        return along_trajectory(rate, trajectory[index], goal, max_states)


def energy_rate_nonpositive_fraction(rate: Tensor, tolerance: float = DEFAULT_ENERGY_TOLERANCE) -> Tensor:
    """Fraction of the sampled states at which ``dH/dt ≤ tolerance · scale`` (a relative
    allowance for the float32 round-off of the cancelling terms); non-finite counts as a rise.

    Shapes:
        rate: ``[S, trials, 2]`` from :func:`policy_energy_rate`; output: ``[trials]``
    """
    if rate.dim() != 3 or rate.shape[-1] != 2:
        raise ValueError(f"rate must be [samples, trials, 2], got {list(rate.shape)}")
    if not tolerance >= 0:
        raise ValueError(f"energy tolerance must be non-negative, got {tolerance!r}")
    nonpositive = rate[..., 0] <= tolerance * rate[..., 1]
    return nonpositive.to(rate.dtype).mean(dim=0)


def summarise(values: Tensor | Sequence[float]) -> dict[str, Any]:
    """Mean ± std (and min, max) over the finite values; ``count`` finite of ``total``.

    The std is the sample standard deviation (``n − 1``), 0 for a single value; all
    statistics are ``None`` when no value is finite.
    """
    values = torch.as_tensor(values, dtype=torch.float64).flatten()
    finite = values[torch.isfinite(values)]
    total, count = values.numel(), finite.numel()
    if count == 0:
        return {"mean": None, "std": None, "min": None, "max": None, "count": 0, "total": total}
    std = float(finite.std()) if count > 1 else 0.0
    return {
        "mean": float(finite.mean()),
        "std": std,
        "min": float(finite.min()),
        "max": float(finite.max()),
        "count": count,
        "total": total,
    }
