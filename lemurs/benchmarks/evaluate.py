"""Closed-loop evaluation: wall time and peak memory of one team size's full evaluation —
the expert's rollouts, the learned policy's rollouts and every metric
(:func:`lemurs.studies.evaluate.evaluate_team_size`) — for 64 robots x 250 steps x 10 trials by
default. Each case runs in a fresh ``spawn`` subprocess so that peak RSS figures do not mix.

Reference: the authors' released evaluation path needs about 86 s and 16.5 GB for one
64-robot trial; the target here is 10 s for all 10 trials (1 torch thread). The policy is an
untrained one (``--checkpoint`` times a trained one instead); the cost grows with the
neighbourhood sizes, so flocking from its packed evaluation starts (N(0, 0.5²) positions:
every robot within range of every other at n = 64) is far slower than swapping, and an
untrained flocking policy keeps the flock packed for the whole rollout.
"""

from __future__ import annotations

import argparse
from typing import Any

from lemurs.bench import run_case

TARGET_SECONDS = 10.0
REFERENCE = "86 s and 16.5 GB per 64-robot trial (released code)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robots", type=int, nargs="+", default=[64], help="team sizes (default 64)")
    parser.add_argument("--trials", type=int, default=10, help="trials per team size, batched (default 10)")
    parser.add_argument("--steps", type=int, default=250, help="Euler steps per rollout (default 250 = 10 s)")
    parser.add_argument(
        "--tasks", nargs="+", default=["fixed_swapping", "time_varying_swapping"], help="tasks (default the two swapping tasks)"
    )
    parser.add_argument("--backbone", default="self_attention", help="backbone of the untrained policy (default self_attention)")
    parser.add_argument("--checkpoint", default=None, help="time this checkpoint instead of an untrained policy (its task only)")
    parser.add_argument("--in-process", action="store_true", help="run every case in this process (peak RSS then accumulates)")


def measure_case(task: str, robots: int, trials: int, steps: int, backbone: str, checkpoint: str | None, threads: int, repeats: int) -> dict[str, Any]:
    """Time one evaluation of ``robots`` robots in this process."""
    import torch

    from lemurs.bench import current_rss_mb, median_time, peak_rss_mb
    from lemurs.checkpoints import load_policy
    from lemurs.studies.evaluate import evaluate_team_size
    from lemurs.head import create_policy

    torch.set_num_threads(threads)
    if checkpoint is not None:
        policy = load_policy(checkpoint)
    else:  # seeded: the same untrained weights in every case and every run
        torch.manual_seed(0)
        policy = create_policy(backbone, task, robots=4)
        if not policy.any_team_size:
            torch.manual_seed(0)
            policy = create_policy(backbone, task, robots=robots)
    rss_before = current_rss_mb()
    phases: dict[str, float] = {}
    outcome: dict[str, Any] = {}

    def run_once() -> None:
        evaluation = evaluate_team_size(policy, robots, trials=trials, steps=steps, seed=0)
        if evaluation.record["status"] != "evaluated":
            raise RuntimeError(evaluation.record["reason"])
        phases.update(evaluation.timing)
        outcome["loss"] = evaluation.record["metrics"]["loss_per_robot"]["mean"]
        outcome["diverged"] = evaluation.record["metrics"]["diverged"]["mean"]

    median, times = median_time(run_once, repeats=repeats, warmup=0)
    return {
        "task": policy.task.name,
        "backbone": policy.backbone_name,
        "policy": "checkpoint" if checkpoint else "untrained",
        "robots": robots,
        "trials": trials,
        "steps": steps,
        "seconds": median,
        "min_seconds": min(times),
        "seconds_per_trial": median / trials,
        "expert_s": phases.get("expert"),
        "learned_s": phases.get("learned"),
        "metrics_s": phases.get("metrics"),
        "rss_before_mb": rss_before,
        "peak_rss_mb": peak_rss_mb(),
        "target_s": TARGET_SECONDS,
        "meets_target": "yes" if median < TARGET_SECONDS else "NO",
        "loss_per_robot": outcome.get("loss"),
        "threads": torch.get_num_threads(),
    }



def run(args: argparse.Namespace) -> list[dict[str, Any]]:
    from lemurs.checkpoints import load_policy
    from lemurs.tasks import TASKS

    if args.checkpoint is not None:
        tasks = [load_policy(args.checkpoint).task.name]
    else:
        tasks = [TASKS.resolve(name) for name in args.tasks]
    for name, value in (("--trials", args.trials), ("--steps", args.steps), ("--repeats", args.repeats)):
        if value < 1:
            raise SystemExit(f"lemurs bench evaluate: {name} must be at least 1, got {value}")
    rows = []
    for task in tasks:
        for robots in args.robots:
            arguments = (task, robots, args.trials, args.steps, args.backbone, args.checkpoint, args.threads, args.repeats)
            rows.append(run_case(measure_case, arguments, f"evaluate {task} n={robots}", args.in_process))
    print(f"reference: {REFERENCE}; target: {TARGET_SECONDS:g} s for every trial together")
    return rows
