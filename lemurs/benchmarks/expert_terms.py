"""How much of a swapping expert a matched policy can represent: the expert without its pair term.

A matched policy's control is ``u = −∇_p U + (J_vv − R_vv) v`` (method §3.1): at rest, a potential's
gradient. The swapping experts are a spring and damper to the goal
(:meth:`~lemurs.tasks.swapping.SwappingTask.goal_control`, of that form) plus a pair term
(:meth:`~lemurs.tasks.swapping.SwappingTask.pair_control`). The ``paper`` pair term is the
gradient of a pair potential; the ``release`` one pushes both robots of a pair within 2 m the
same way (every component ≥ 0), which no pair potential does: a potential that sees only the
robots' offsets exerts forces that sum to zero over the team, while this one drives the team's
centroid, the harder the more pairs are close.

For each swapping task, variant and team size, from the evaluation starts (seed ``--seed``, the
expert's trajectories redrawn as ``lemurs evaluate`` does) over the same 10 s, one row:

- ``pair_term``: mean ‖pair term‖ per robot and step along the expert's trajectories [m/s²];
- ``pair_sum``: mean ‖Σ_i pair term_i‖ / n, the part that drives the centroid (0 for a potential);
- ``loss_per_robot``: the test loss per robot (``trajectory_loss``, as ``lemurs evaluate``) of the
  expert *without* its pair term against the expert — what a policy that keeps the spring and
  damper and drops the pair term scores; ``growth``: over the smallest n of the row's task;
- ``final_without`` / ``final_expert``: final distance to the goals [m].

No timing: the ``--repeats`` option is unused.
"""

from __future__ import annotations

import argparse
from typing import Any

SWAPPING_TASKS = ("fixed_swapping", "time_varying_swapping")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--tasks", nargs="+", default=list(SWAPPING_TASKS), help="swapping tasks (default both)")
    parser.add_argument("--variants", nargs="+", default=["release", "paper"], help="expert variants (default both)")
    parser.add_argument("--robots", type=int, nargs="+", default=[4, 12, 64], help="team sizes (default 4 12 64)")
    parser.add_argument("--trials", type=int, default=10, help="trials per team size (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the evaluation starts (default 0)")


def measure(task_name: str, variant: str, robots: int, trials: int, seed: int) -> dict[str, Any]:
    """One row: the expert and the expert without its pair term from the same starts."""
    import torch

    from lemurs.studies.evaluate import expert_rollouts
    from lemurs.tasks import create_task
    from lemurs.tasks.distances import final_goal_distance, trajectory_loss

    task = create_task(task_name, robots=robots, variant=variant)
    if not hasattr(task, "pair_control"):
        raise SystemExit(f"bench expert-terms: {task_name} has no pair term; swapping tasks: {', '.join(SWAPPING_TASKS)}")
    with torch.no_grad():
        state, goal, expert = expert_rollouts(task, trials, task.samples, seed)
        without = task.simulate_expert(state, goal, task.samples, control=task.goal_control)
        pair = task.pair_control(expert[:-1].flatten(0, 1))  # [steps·trials, n, 2]
    return {
        "task": task_name,
        "variant": variant,
        "robots": robots,
        "trials": trials,
        "pair_term": torch.linalg.vector_norm(pair, dim=-1).mean().item(),
        "pair_sum": (torch.linalg.vector_norm(pair.sum(1), dim=-1) / robots).mean().item(),
        "loss_per_robot": trajectory_loss(without, expert, per_robot=True).mean().item(),
        "final_without": final_goal_distance(without, goal)[0].mean().item(),
        "final_expert": final_goal_distance(expert, goal)[0].mean().item(),
    }


def run(args: argparse.Namespace) -> list[dict[str, Any]]:
    import torch

    torch.set_num_threads(args.threads)
    rows = []
    for task_name in args.tasks:
        for variant in args.variants:
            case = [measure(task_name, variant, n, args.trials, args.seed) for n in args.robots]
            smallest = min(case, key=lambda row: row["robots"])["loss_per_robot"]
            for row in case:
                row["growth"] = row["loss_per_robot"] / smallest if smallest > 0 else None
            rows.extend(case)
    return rows
