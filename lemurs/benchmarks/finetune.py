"""One step of ``lemurs finetune``, eager and compiled, alternating in one process.

A step rolls out ``--trials`` fresh starts at each ``--robots`` size for the task's 250 Euler
steps with gradients and backpropagates the closed-loop objective through them (the command's
defaults: teams of 4, 12 and 64, 8 starts each). For each checkpoint (default the shipped
fixed-swapping example) the eager policy and, with ``--compile``, the compiled one
(``load_policy(..., compile=True)``) take ``--repeats`` single steps in turn from the same
weights each round, after one untimed compiled step (the compile, or the load from Inductor's
on-disk cache, and the check against eager), reported as ``first_step_s``. Reported per mode:
the median seconds per step, the objective of the first timed round (the same starts for both
modes) and, for the compiled row, ``speedup`` = eager / compiled and the objective's relative
difference to eager.
"""

from __future__ import annotations

import argparse
from typing import Any

DEFAULT_CHECKPOINT = "examples/pretrained/fixed_swapping-self_attention.ckpt"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoints", nargs="+", default=[DEFAULT_CHECKPOINT], help=f"policies (default {DEFAULT_CHECKPOINT})")
    parser.add_argument("--robots", type=int, nargs="+", default=[4, 12, 64], help="team sizes of a step (default 4 12 64)")
    parser.add_argument("--trials", type=int, default=8, help="starts per team size (default 8)")
    parser.add_argument("--compile", action="store_true", help="also time the compiled rollouts, alternating with eager")
    parser.add_argument("--in-process", action="store_true", help="run every case in this process (RSS accumulates)")


def measure_case(checkpoint: str, robots: list[int], trials: int, threads: int, repeats: int, compile: bool) -> dict[str, Any]:
    """Rows of one checkpoint (one per mode), timed in this process."""
    import copy
    import statistics
    import time

    import torch

    from lemurs.bench import peak_rss_mb
    from lemurs.checkpoints import load_policy
    from lemurs.compiled import execution_path
    from lemurs.training.finetune import finetune

    torch.set_num_threads(threads)
    source = load_policy(checkpoint)
    policies = {"eager": source}
    extra: dict[str, Any] = {}
    if compile:
        policies["compiled"] = load_policy(checkpoint, compile=True)
        begin = time.perf_counter()
        finetune(policies["compiled"], steps=1, robots=robots, trials=trials, seed=10_000)
        extra["first_step_s"] = time.perf_counter() - begin
    weights = copy.deepcopy(source.state_dict())
    seconds: dict[str, list[float]] = {mode: [] for mode in policies}
    objective: dict[str, float] = {}
    for round_ in range(repeats):
        for mode, policy in policies.items():
            policy.load_state_dict(weights)
            record = finetune(policy, steps=1, robots=robots, trials=trials, seed=round_)[0]
            seconds[mode].append(record["seconds"])
            objective.setdefault(mode, record["objective"])
    rows = []
    for mode, policy in policies.items():
        row: dict[str, Any] = {
            "checkpoint": checkpoint,
            "task": source.task.name,
            "robots": " ".join(map(str, robots)),
            "trials": trials,
            "mode": mode,
            "rollouts": execution_path(policy),
            "seconds_per_step": statistics.median(seconds[mode]),
            "min_seconds": min(seconds[mode]),
            "objective": objective[mode],
            "threads": torch.get_num_threads(),
            "peak_rss_mb": peak_rss_mb(),
        }
        if mode == "compiled":
            row.update(extra, speedup=statistics.median(seconds["eager"]) / row["seconds_per_step"])
            row["objective_rel_diff"] = abs(objective[mode] / objective["eager"] - 1)
        rows.append(row)
    return {"rows": rows}


def run(args: argparse.Namespace) -> list[dict[str, Any]]:
    from lemurs.bench import run_case

    rows: list[dict[str, Any]] = []
    for checkpoint in args.checkpoints:
        arguments = (checkpoint, list(args.robots), args.trials, args.threads, args.repeats, args.compile)
        rows.extend(run_case(measure_case, arguments, f"finetune {checkpoint}", args.in_process)["rows"])
    return rows
