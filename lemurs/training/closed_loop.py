"""Training aimed at the closed loop (method §3.1, §4): what the robots do over the 10 s.

* :func:`closed_loop_distance` rolls a policy out under what the robots execute
  (``ṗ = v, v̇ = u``) from seeded evaluation starts and returns the final distance to the
  goals: the validation metric that chooses the best checkpoint (``val_final_distance``);
  :func:`closed_loop_scores` adds the test loss per robot against the expert from the same
  starts over the same 10 s (``val_tracking_loss``) and the interaction ratio
  (``val_interaction_ratio``), the other closed-loop choices.
* :func:`closed_loop_objective` scores a rollout by where it ends and how close its robots
  come: what ``lemurs finetune`` (:mod:`lemurs.training.finetune`) backpropagates through the
  whole 10 s.
* :class:`ExpertRelabelling` rolls the current policy out from fresh starts, labels short
  windows from the states it visits with the task's expert (DAgger-style: the expert's own
  closed loop from each visited state), and keeps the latest ones for training.

Plain torch; the LightningModule (:mod:`lemurs.training.module`) calls these.
"""

from __future__ import annotations

import torch
from torch import Tensor

from lemurs.head import PortHamiltonianPolicy
from lemurs.tasks.distances import final_goal_distance, interaction_ratio, trajectory_loss

#: A visited state farther than this from every goal is not relabelled (a diverging rollout:
#: the expert's windows from there would dominate the loss).
RELABEL_MAX_DISTANCE = 20.0
#: Pairs closer than this [m] are penalised by :func:`closed_loop_objective` (the fixed-swapping
#: expert itself comes to 0.08 / 0.03 m at n = 4 / 12, so a larger margin holds robots back).
DEFAULT_SAFE_DISTANCE = 0.05
#: Added to the squared pair distances of :func:`closed_loop_objective` [m²].
PAIR_SMOOTHING = 1e-9


def closed_loop_objective(
    trajectory: Tensor, goal: Tensor, tail: int, safe_distance: float = DEFAULT_SAFE_DISTANCE, collision_weight: float = 10.0
) -> tuple[Tensor, Tensor, Tensor]:
    """``reach + w · collide`` of a rollout, and its two terms.

    ``reach = mean over the last `tail` samples, trials and robots of ‖p_i(t) − p̄_i‖²`` and
    ``collide = mean over samples and trials of Σ_{i≠j} max(0, d_safe − ‖p_i(t) − p_j(t)‖)²``
    (every ordered pair, dense over the team: meant for training sizes).

    Shapes:
        trajectory: ``[K + 1, B, n, 4]``; goal: ``[B, n, 4]``; outputs: scalars
    """
    position = trajectory[..., :2]
    reach = (position[-tail:] - goal[..., :2]).pow(2).sum(-1).mean()
    robots = position.shape[-2]
    offset = position.unsqueeze(-2) - position.unsqueeze(-3)  # [K + 1, B, n, n, 2]
    apart = ~torch.eye(robots, dtype=torch.bool, device=position.device)
    # smoothed by 1e-9 m² so that the slope stays finite where two robots (or a robot and
    # itself, masked) coincide
    distance = (offset.pow(2).sum(-1) + PAIR_SMOOTHING).sqrt()
    hinge = torch.relu(safe_distance - distance) * apart
    collide = hinge.pow(2).sum((-1, -2)).mean()
    return reach + collision_weight * collide, reach, collide


def closed_loop_scores(
    policy: PortHamiltonianPolicy, robots: int, trials: int = 10, seed: int = 0, steps: int | None = None
) -> tuple[Tensor, Tensor, Tensor]:
    """Per trial: the mean final distance to the goal, the test loss per robot against the
    expert from the same start, and the interaction ratio (the tracking error of the
    positions against the expert's over that of the task's no-interaction reference,
    :func:`~lemurs.tasks.distances.tracking_error`); ``+inf`` all three where the rollout diverged.

    The policy is rolled out with ``robots`` robots for ``steps`` steps (default the task's
    ``K``, 10 s) under ``torch.no_grad`` from ``task.sample_evaluation_initial`` with a
    generator seeded by ``seed`` (the starts ``lemurs evaluate`` uses for the same seed); the
    loss is :func:`~lemurs.tasks.distances.trajectory_loss` (method §4) against
    ``task.simulate_expert`` from those starts.

    Shapes:
        output: ``[trials]``, ``[trials]``
    """
    task = policy.task_for(robots)
    generator = torch.Generator().manual_seed(int(seed))
    state, goal = task.sample_evaluation_initial(trials, generator)
    parameter = next(policy.parameters())
    state, goal = state.to(parameter), goal.to(parameter)
    steps = int(task.samples if steps is None else steps)
    was_training = policy.training
    policy.eval()
    with torch.no_grad():
        trajectory = policy.rollout(state, goal, steps, dynamics="robots")
        expert = task.simulate_expert(state, goal, steps).to(trajectory)
        reference = task.simulate_expert(state, goal, steps, control=task.reference_control).to(trajectory)
    policy.train(was_training)
    distance, _ = final_goal_distance(trajectory, goal)
    finite = torch.isfinite(trajectory).all(dim=(0, 2, 3))
    diverged = torch.full_like(distance, float("inf"))
    kept = torch.where(finite[None, :, None, None], trajectory, expert)
    loss = trajectory_loss(kept, expert)
    ratio = interaction_ratio(kept, reference, expert)
    return torch.where(finite, distance, diverged), torch.where(finite, loss, diverged), torch.where(finite, ratio, diverged)


def closed_loop_distance(
    policy: PortHamiltonianPolicy, robots: int, trials: int = 10, seed: int = 0, steps: int | None = None
) -> Tensor:
    """The first of :func:`closed_loop_scores`: mean final distance to the goal per trial
    (``+inf`` where the rollout diverged).

    Shapes:
        output: ``[trials]``
    """
    return closed_loop_scores(policy, robots, trials, seed, steps)[0]


def energy_rises(policy: PortHamiltonianPolicy, trajectory: Tensor, goal: Tensor, tolerance: float = 1e-5) -> Tensor:
    """``mean over trials of Σ_k max(0, (H_{k+1} − H_k) / |H_k| − tolerance)``: the rises of the
    learned ``H_θ`` from one executed sample to the next beyond a relative ``tolerance`` (the
    hinge of ``lemurs evaluate``'s "H non-increasing", whose tolerance is 1e-5).

    Shapes:
        trajectory: ``[K + 1, B, n, 4]``; goal: ``[B, n, 4]``; output: scalar
    """
    samples, batch = trajectory.shape[0], trajectory.shape[1]
    states = trajectory.flatten(0, 1)
    energy = policy.energy(states, goal.unsqueeze(0).expand(samples, *goal.shape).flatten(0, 1)).view(samples, batch)
    relative = (energy[1:] - energy[:-1]) / energy[:-1].abs().clamp(min=1e-12)
    return torch.relu(relative - tolerance).sum(0).mean()


class ExpertRelabelling:
    """A buffer of expert-labelled windows from states the policy visits (DAgger-style).

    Args:
        robots: the team sizes to relabel at.
        trials: fresh starts rolled out per refresh and team size.
        windows: windows labelled per refresh and team size (random visited states).
        window: samples per window (the training window).
        capacity: windows kept per team size (the newest).
        seed: seed of the starts and of the chosen states.

    Shapes:
        :meth:`batch` returns ``{"trajectory": [window, B, n, 4], "goal": [B, n, 4]}``
    """

    def __init__(self, robots: list[int], trials: int, windows: int, window: int, capacity: int, seed: int = 0) -> None:
        self.robots = list(robots)
        self.trials = trials
        self.windows = windows
        self.window = window
        self.capacity = capacity
        self.generator = torch.Generator().manual_seed(int(seed))
        self.buffers: dict[int, dict[str, Tensor]] = {}

    def refresh(self, policy: PortHamiltonianPolicy) -> None:
        """Roll the policy out and add expert windows from the states it visited."""
        for robots in self.robots:
            task = policy.task_for(robots)
            state, goal = task.sample_initial(self.trials, self.generator)
            parameter = next(policy.parameters())
            state, goal = state.to(parameter), goal.to(parameter)
            was_training = policy.training
            policy.eval()
            with torch.no_grad():
                visited = policy.rollout(state, goal, int(task.samples) - 1, dynamics="robots")  # [K, T, n, 4]
            policy.train(was_training)
            distance = (visited[..., :2] - goal[..., :2]).norm(dim=-1).amax(dim=-1)  # [K, T]
            usable = torch.isfinite(visited).all(dim=(-1, -2)) & (distance < RELABEL_MAX_DISTANCE)
            candidates = usable.nonzero()
            if candidates.shape[0] == 0:
                continue
            pick = candidates[torch.randint(0, candidates.shape[0], (self.windows,), generator=self.generator)]
            starts, goals = visited[pick[:, 0], pick[:, 1]], goal[pick[:, 1]]
            labelled = task.simulate_expert(starts.cpu(), goals.cpu(), self.window - 1).to(parameter)
            keep = torch.isfinite(labelled).all(dim=(0, 2, 3))
            fresh = {"trajectory": labelled[:, keep], "goal": goals[keep]}
            old = self.buffers.get(robots)
            if old is not None:
                fresh = {
                    "trajectory": torch.cat([old["trajectory"], fresh["trajectory"]], dim=1)[:, -self.capacity :],
                    "goal": torch.cat([old["goal"], fresh["goal"]])[-self.capacity :],
                }
            self.buffers[robots] = fresh

    def batch(self, robots: int, size: int) -> dict[str, Tensor] | None:
        """``size`` windows drawn from the buffer of ``robots`` (``None`` while it is empty)."""
        buffer = self.buffers.get(robots)
        if buffer is None or buffer["goal"].shape[0] == 0:
            return None
        index = torch.randint(0, buffer["goal"].shape[0], (size,), generator=self.generator)
        return {"trajectory": buffer["trajectory"][:, index], "goal": buffer["goal"][index]}
