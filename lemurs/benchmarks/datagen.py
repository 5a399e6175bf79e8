"""Dataset generation: wall time and peak memory to simulate the expert demonstrations of
each task (400 training + 400 evaluation trajectories x 250 samples by default), without
the cache (:func:`lemurs.data.generate_demonstrations`: starts, Euler rollouts, NaN redraws
and the metadata metrics). Each case runs in a fresh ``spawn`` subprocess so that peak RSS
figures do not mix. Targets (1 torch thread): < 1 s at n = 4, < 30 s at n = 64.
"""

from __future__ import annotations

import argparse
from typing import Any

from lemurs.bench import run_case

#: (largest team size, seconds) pairs: the target for a case is the first with n <= size.
TARGETS: tuple[tuple[int, float], ...] = ((4, 1.0), (64, 30.0))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robots", type=int, nargs="+", default=[4, 64], help="team sizes (default 4 64)")
    parser.add_argument("--trajectories", type=int, default=400, help="trajectories per split (default 400)")
    parser.add_argument("--samples", type=int, default=250, help="samples per trajectory (default 250)")
    parser.add_argument("--tasks", nargs="+", default=None, help="tasks (default: every registered task)")
    parser.add_argument("--variant", default="release", help="expert variant (default release)")
    parser.add_argument(
        "--in-process", action="store_true", help="run every case in this process (peak RSS then accumulates)"
    )


def target_seconds(robots: int) -> float | None:
    for size, seconds in TARGETS:
        if robots <= size:
            return seconds
    return None


def measure_case(task: str, robots: int, trajectories: int, samples: int, variant: str, threads: int, repeats: int) -> dict[str, Any]:
    """Time :func:`generate_demonstrations` for one case in this process."""
    import torch

    from lemurs.bench import current_rss_mb, median_time, peak_rss_mb
    from lemurs.data import dataset_config, generate_demonstrations

    torch.set_num_threads(threads)
    config = dataset_config(task, robots=robots, trajectories=trajectories, samples=samples, variant=variant)
    rss_before = current_rss_mb()
    info: dict[str, Any] = {}

    def generate() -> None:
        _, details = generate_demonstrations(config)
        info.update(details)

    median, times = median_time(generate, repeats=repeats, warmup=1 if robots <= 16 else 0)
    target = target_seconds(robots)
    return {
        "task": config["task"],
        "robots": robots,
        "trajectories": f"{trajectories}+{trajectories}",
        "samples": samples,
        "seconds": median,
        "min_seconds": min(times),
        "ms_per_step": 1000.0 * median / (2 * (samples - 1)),
        "rss_before_mb": rss_before,
        "peak_rss_mb": peak_rss_mb(),
        "redrawn": sum(info.get("redrawn", {}).values()),
        "target_s": target if target is not None else "",
        "meets_target": "" if target is None else ("yes" if median < target else "NO"),
        "threads": torch.get_num_threads(),
    }



def run(args: argparse.Namespace) -> list[dict[str, Any]]:
    from lemurs.tasks import TASKS, list_tasks

    tasks = [TASKS.resolve(name) for name in args.tasks] if args.tasks else list_tasks()
    rows = []
    for task in tasks:
        for robots in args.robots:
            arguments = (task, robots, args.trajectories, args.samples, args.variant, args.threads, args.repeats)
            rows.append(run_case(measure_case, arguments, f"datagen {task} n={robots}", args.in_process))
    return rows
