"""Closed-loop rollouts without gradients: ``policy.rollout`` for 250 steps (10 s at T = 0.04).

For each task (default fixed and time-varying swapping) and team size (default n = 4, 16,
64, 256, 1024), one batch of teams (default 1) is rolled out from the task's evaluation
starts under ``torch.no_grad`` with the policy's solver (Euler). Reported: the median wall
time, the time per robot-step (seconds / (steps × robots × teams)), the mean neighbourhood
size ``|S_i|`` along the rollout (``members_per_robot``) and its mean square
(``members_squared_per_robot``: self-attention's work per ego grows with ``|S_i|²``), the time
per member-step (seconds / Σ_k Σ_i |S_i|: what a step's cost follows as a team's graph thins
out), and the peak RSS of a fresh ``spawn`` subprocess per case. The policy is the untrained self-attention policy
(seeded) unless ``--checkpoint`` gives a trained one; the head's cost is O(edges), so a
trained policy differs only through the time-varying graphs it produces.

``--compile`` rolls out with the compiled head (``create_policy(..., compile=True)``); its
first (short) rollout — the compile and the check against eager — is timed apart as
``compile_s``, and one full rollout after it as ``warmup_s`` (graphs of the widths a
time-varying team meets later compile there). ``--eager-too`` adds the eager rollout of each
case to the same process, alternating with the compiled one, with ``speedup`` = eager /
compiled. ``--ungrouped-too``
adds the eager rollout with every encoder called once on the whole padded token set
(``lemurs.width_groups.disabled``), alternating with the default (width groups from 2 048
egos), with ``grouping_speedup`` = ungrouped / default. ``--token-major-too`` adds the eager
rollout with the width groups' self-attention kept in the ``[N, S, F]`` layout
(``ego_last_layout(allowed=False)``), alternating with the default (ego-last inside the
groups), with ``ego_last_speedup`` = token-major / default. ``--profile`` prints where one
more rollout of each case spends its time (``torch.profiler``, operators by self CPU time).
"""

from __future__ import annotations

import argparse
from typing import Any, Callable

from lemurs.bench import run_case


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robots", type=int, nargs="+", default=[4, 16, 64, 256, 1024], help="team sizes")
    parser.add_argument(
        "--tasks", nargs="+", default=["fixed_swapping", "time_varying_swapping"], help="tasks (default both swappings)"
    )
    parser.add_argument("--steps", type=int, default=250, help="rollout steps (default 250)")
    parser.add_argument("--teams", type=int, default=1, help="teams rolled out together (default 1)")
    parser.add_argument("--backbone", default="self_attention", help="backbone of the untrained policy")
    parser.add_argument("--checkpoint", default=None, help="a trained policy checkpoint instead")
    parser.add_argument("--compile", action="store_true", help="roll out with the compiled head")
    parser.add_argument("--eager-too", action="store_true", help="with --compile: also time eager, interleaved")
    parser.add_argument(
        "--ungrouped-too", action="store_true", help="also time eager without width groups, interleaved"
    )
    parser.add_argument(
        "--token-major-too", action="store_true", help="also time eager with the groups' attention kept [N, S, F], interleaved"
    )
    parser.add_argument("--profile", action="store_true", help="print a torch.profiler table of one more rollout per case")
    parser.add_argument("--in-process", action="store_true", help="run every case in this process (RSS accumulates)")


def _alternate(variants: dict[str, Callable[[], None]], repeats: int) -> dict[str, list[float]]:
    """Wall seconds of each variant, the variants alternating ``repeats`` times (a busy
    machine slows them alike)."""
    import time

    wall: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(repeats):
        for name, run in variants.items():
            begin = time.perf_counter()
            run()
            wall[name].append(time.perf_counter() - begin)
    return wall


def measure_case(
    task_name: str, robots: int, steps: int, teams: int, backbone: str, checkpoint: str | None, threads: int, repeats: int,
    compile: bool = False, eager_too: bool = False, ungrouped_too: bool = False, token_major_too: bool = False,
    profile: bool = False,
) -> dict[str, Any]:  # fmt: skip
    """Time one no-grad rollout case in this process."""
    import statistics
    import time

    import torch

    from lemurs.bench import current_rss_mb, median_time, peak_rss_mb
    from lemurs.head import create_policy
    from lemurs.tasks import create_task

    torch.set_num_threads(threads)
    task = create_task(task_name, robots=robots)
    if checkpoint is not None:
        from lemurs.checkpoints import load_policy

        trained = load_policy(checkpoint)
        config = dict(trained.config)
        config["task"] = {**config["task"], "name": task_name, "robots": robots}
        policy = create_policy(**config, compile=compile)
        policy.load_state_dict(trained.state_dict())
    else:
        torch.manual_seed(0)
        policy = create_policy(backbone, task, compile=compile)
    policy.eval()
    state, goal = task.sample_evaluation_initial(teams, torch.Generator().manual_seed(0))
    rss_before = current_rss_mb()
    final: dict[str, torch.Tensor] = {}
    extra: dict[str, Any] = {}

    def rollout(which: Any = policy) -> None:
        with torch.no_grad():
            final["trajectory"] = which.rollout(state, goal, steps)

    if compile:
        from lemurs.compiled import UNROLL_MAX_STEPS, compiled_state

        begin = time.perf_counter()
        with torch.no_grad():  # as many steps as takes the timed rollouts' path (one window, or per step)
            policy.rollout(state, goal, steps if steps <= UNROLL_MAX_STEPS else UNROLL_MAX_STEPS + 1)
        extra = {"compile_s": time.perf_counter() - begin, "fallback": compiled_state(policy).fallback or "no"}
        begin = time.perf_counter()
        rollout()  # a time-varying graph meets new widths along the way: their graphs compile here, untimed
        extra["warmup_s"] = time.perf_counter() - begin
    if compile and eager_too:
        eager = create_policy(**{**policy.config, "task": task})
        eager.load_state_dict(policy.state_dict())
        eager.eval()
        wall = _alternate({"eager": lambda: rollout(eager), "compiled": rollout}, repeats)
        median, times = statistics.median(wall["compiled"]), wall["compiled"]
        extra.update(eager_seconds=statistics.median(wall["eager"]), speedup=statistics.median(wall["eager"]) / median)
    elif ungrouped_too and not compile:
        from lemurs import width_groups

        def ungrouped_rollout() -> None:
            with width_groups.disabled():
                rollout()

        wall = _alternate({"ungrouped": ungrouped_rollout, "grouped": rollout}, repeats)
        median, times = statistics.median(wall["grouped"]), wall["grouped"]
        ungrouped = statistics.median(wall["ungrouped"])
        extra.update(ungrouped_seconds=ungrouped, grouping_speedup=ungrouped / median)
    elif token_major_too and not compile:
        from lemurs.backbones.layers import ego_last_layout

        def token_major_rollout() -> None:
            with ego_last_layout(False, allowed=False):
                rollout()

        wall = _alternate({"token_major": token_major_rollout, "ego_last": rollout}, repeats)
        median, times = statistics.median(wall["ego_last"]), wall["ego_last"]
        token_major = statistics.median(wall["token_major"])
        extra.update(token_major_seconds=token_major, ego_last_speedup=token_major / median)
    else:
        median, times = median_time(rollout, repeats=repeats, warmup=1 if robots <= 64 and not compile else 0)
    if profile:
        from lemurs.bench import profile_table

        extra["profile"] = f"{task.name}, n = {robots}, one rollout of {steps} steps:\n{profile_table(rollout)}"
    trajectory = final["trajectory"]
    sizes = [policy.neighbourhoods(state)[1].sum(-1).double() for state in trajectory[:-1]]  # |S_i| per step
    members = sum(float(size.sum()) for size in sizes)  # Σ_k Σ_i |S_i|
    squared = sum(float(size.pow(2).sum()) for size in sizes)  # Σ_k Σ_i |S_i|²
    return {
        "task": task.name,
        "robots": robots,
        "teams": teams,
        "steps": steps,
        "solver": policy.solver,
        "mode": "compiled" if compile else "eager",
        **extra,
        "seconds": median,
        "min_seconds": min(times),
        "us_per_robot_step": 1e6 * median / (steps * robots * teams),
        "ms_per_step": 1000.0 * median / steps,
        "members_per_robot": members / (steps * robots * teams),
        "members_squared_per_robot": squared / (steps * robots * teams),
        "us_per_member_step": 1e6 * median / members,
        "finite": bool(torch.isfinite(trajectory).all()),
        "rss_before_mb": rss_before,
        "peak_rss_mb": peak_rss_mb(),
        "threads": torch.get_num_threads(),
    }



def run(args: argparse.Namespace) -> list[dict[str, Any]]:
    from lemurs.backbones import BACKBONES
    from lemurs.tasks import TASKS

    backbone = BACKBONES.resolve(args.backbone)
    rows = []
    for task in [TASKS.resolve(name) for name in args.tasks]:
        for robots in args.robots:
            arguments = (task, robots, args.steps, args.teams, backbone, args.checkpoint, args.threads, args.repeats,
                         args.compile, args.eager_too, args.ungrouped_too, args.token_major_too, args.profile)  # fmt: skip
            row = run_case(measure_case, arguments, f"rollout {task} n={robots}", args.in_process)
            profile = row.pop("profile", None)
            if profile:
                print(profile)
            rows.append(row)
    return rows
