"""Where the learned energy rises along what the robots execute: the Euler step against dH/dt.

With the matched head ``dH/dt = −vᵀ R_vv v ≤ 0`` along ``ṗ = v, v̇ = u`` in continuous time
(method §3.1); the robots and the evaluation take Euler steps of T = 0.04 s, and an Euler step
adds ``O(T²)`` to H (from rest exactly ``½ T² ‖u‖²``: the step keeps ``p`` and sets ``v = T u``).
For each checkpoint (default the three shipped examples) and team size, the policy is rolled
out from the evaluation starts (seed ``--seed``) for the same 10 s with the step T divided by
each of ``--divisions``. One row per (checkpoint, n, division):

- ``h_nonincreasing``: fraction of the Euler steps along which H does not rise (relative
  tolerance 1e-5, as ``lemurs evaluate``);
- ``rising_steps_per_trial``, ``rising_within_first_s`` and ``rising_at_edge_changes``: how many
  steps rise per trial, and the shares of them in the first second and on steps where a disk
  graph gains or loses an edge (where H itself jumps unless ``model.energy_context: pairwise``);
- ``largest_relative_rise``: the largest ``ΔH / H`` of a step (an integrator error shrinks as
  T²: 4× per halving);
- ``dhdt_nonpositive``: fraction of the sampled states (every 5th of the T grid) at which the
  continuous-time ``dH/dt = ∇H · [v, u] ≤ 0``.

No timing: the ``--repeats`` option is unused.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "pretrained"
DEFAULT_CHECKPOINTS = tuple(
    str(EXAMPLES / f"{task}-self_attention.ckpt") for task in ("fixed_swapping", "time_varying_swapping", "flocking")
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoints", nargs="+", default=list(DEFAULT_CHECKPOINTS), help="policies (default the examples)")
    parser.add_argument("--robots", type=int, nargs="+", default=[4, 12, 64], help="team sizes (default 4 12 64)")
    parser.add_argument("--divisions", type=int, nargs="+", default=[1, 2, 4, 8], help="T divided by these (default 1 2 4 8)")
    parser.add_argument("--trials", type=int, default=10, help="trials per team size (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the evaluation starts (default 0)")


def edge_changes(task: Any, trajectory: Any, chunk: int = 64) -> Any:
    """Whether the communication graph differs between samples t and t + 1, ``[steps, trials]``
    (all false for a fixed graph)."""
    import torch

    samples, trials = trajectory.shape[:2]
    if task.communication_range is None:
        return torch.zeros(samples - 1, trials, dtype=torch.bool)
    changed = []
    previous = None
    for start in range(0, samples, chunk):
        position = trajectory[start : start + chunk, ..., :2]
        linked = torch.cdist(position, position) < task.communication_range  # [c, trials, n, n]
        if previous is not None:
            linked = torch.cat([previous, linked])
        changed.append((linked[1:] != linked[:-1]).flatten(2).any(-1))
        previous = linked[-1:]
    return torch.cat(changed)


def measure(policy: Any, robots: int, division: int, trials: int, seed: int) -> dict[str, Any]:
    """One row: the policy rolled out with ``robots`` robots for the task's horizon at step T / ``division``."""
    import torch

    from lemurs.studies.metrics import (
        DEFAULT_ENERGY_TOLERANCE,
        energy_nonincreasing_fraction,
        energy_rate_nonpositive_fraction,
        policy_energy,
        policy_energy_rate,
    )

    if isinstance(division, bool) or not isinstance(division, int) or division < 1:
        raise SystemExit(f"lemurs bench euler-energy: divisions must be positive integers, got {division!r}")
    task = policy.task_for(robots)
    state, goal = task.sample_evaluation_initial(trials, torch.Generator().manual_seed(int(seed)))
    steps = int(task.samples) * division
    with torch.no_grad():
        trajectory = policy.rollout(state, goal, steps, step=task.step / division, dynamics="robots")
    energy = policy_energy(policy, trajectory, goal)
    change = energy[1:] - energy[:-1]
    rising = ~(change <= DEFAULT_ENERGY_TOLERANCE * energy[:-1].abs())
    first_second = int(round(1.0 / (task.step / division)))
    relative = torch.where(energy[:-1].abs() > 0, change / energy[:-1].abs(), torch.zeros_like(change))
    rate = policy_energy_rate(policy, trajectory, goal, stride=5 * division)
    return {
        "task": task.name,
        "robots": robots,
        "division": division,
        "step_s": task.step / division,
        "h_nonincreasing": float(energy_nonincreasing_fraction(energy).mean()),
        "rising_steps_per_trial": float(rising.sum()) / trials,
        "rising_within_first_s": float(rising[:first_second].sum()) / max(1, int(rising.sum())),
        "rising_at_edge_changes": float((rising & edge_changes(task, trajectory)).sum()) / max(1, int(rising.sum())),
        "largest_relative_rise": float(relative.max()),
        "dhdt_nonpositive": float(energy_rate_nonpositive_fraction(rate).mean()),
    }


def run(args: argparse.Namespace) -> list[dict[str, Any]]:
    from lemurs.checkpoints import load_policy

    rows = []
    for checkpoint in args.checkpoints:
        policy = load_policy(checkpoint).eval()
        for robots in args.robots:
            for division in args.divisions:
                rows.append({"checkpoint": Path(checkpoint).name, **measure(policy, robots, division, args.trials, args.seed)})
    return rows
