"""One training step of every registered backbone: the rollout of a demonstration window
with Euler (5 samples by default), the MSE loss against it, backward, and one Adam step, at
batch 100 and n = 4 on fixed swapping. Median wall time per step (``ms``), median CPU time of
this process per step (``cpu_ms``: on a busy machine it stays close to what an idle one's wall
time would be, for one thread) and peak RSS; each backbone runs in a fresh ``spawn``
subprocess so that peak RSS figures do not mix (``--in-process`` runs them all here instead).

Reference: the authors' released code needs 241 ms (self-attention, 1 thread), 64–79 ms (MLP),
67–75 ms (GNN) and 86–92 ms (GNNSA, 2 threads) per step at batch 100, n = 4; the target is at
least 5× faster for each. ``--profile``
prints where the time of the steps goes (``torch.profiler``, operators by self CPU time).

``--compile`` times the compiled head (``create_policy(..., compile=True)``) beside eager, steps
interleaved in the same process (so a shared machine slows both alike): rows per backbone,
head structure (``--structures``), team size (``--robots``) and batch (``--batch``) with
``speedup`` over eager and, where the release has a figure, over the release; the compile
(with the check against eager) is timed separately as ``compile_s``. ``--per-step-too`` adds the
compiled head with one compiled call per Euler step (instead of the whole window as one,
``lemurs.compiled.euler_window``), with ``window_speedup`` = per step / window.
"""

from __future__ import annotations

import argparse
from typing import Any

from lemurs.bench import run_case

#: The released code's step times in ms (batch 100, n = 4), low and high: self-attention at one
#: thread, the baselines at two (idle machine).
REFERENCE_MS: dict[str, tuple[float, float]] = {
    "self_attention": (241.0, 241.0), "mlp": (64.0, 79.0), "gnn": (67.0, 75.0), "gnnsa": (86.0, 92.0),
}  # fmt: skip
#: How much faster than the reference's fastest step each backbone should be.
TARGET_SPEEDUP = 5.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--backbones", nargs="+", default=None, help="backbones to time (default every registered one)")
    parser.add_argument("--batch", type=int, nargs="+", default=[100], help="windows per step (default 100)")
    parser.add_argument("--robots", type=int, nargs="+", default=[4], help="team sizes n (default 4)")
    parser.add_argument("--structures", nargs="+", default=["matched"], help="head structures (default matched)")
    parser.add_argument("--compile", action="store_true", help="also time the compiled head, interleaved with eager")
    parser.add_argument(
        "--per-step-too", action="store_true", help="with --compile: also time the compiled head with one call per Euler step"
    )
    parser.add_argument("--window", type=int, default=5, help="samples per window, start included (default 5)")
    parser.add_argument("--task", default="fixed_swapping", help="task the windows come from (default fixed_swapping)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps before timing (default 2)")
    parser.add_argument("--profile", action="store_true", help="print a torch.profiler table of the timed steps per backbone")
    parser.add_argument("--in-process", action="store_true", help="run every backbone in this process (peak RSS then accumulates)")


def build_policy(backbone: str, task: str, robots: int, structure: str = "matched", compile: bool = False):
    """The policy ``lemurs fit`` would train, with the roles that share weights tied."""
    from lemurs.backbones import backbone_class
    from lemurs.head import create_policy

    policy = create_policy(backbone, task, robots=robots, structure=structure, compile=compile)
    tie = getattr(backbone_class(backbone), "tie_roles", None)
    if tie is not None:  # idempotent: a no-op where the head ties the roles itself
        tie(policy.r_encoder, policy.j_encoder, policy.h_encoder)
    return policy


def measure_backbone(
    backbone: str, task: str, robots: int, batch: int, window: int, threads: int, repeats: int, warmup: int, profile: bool
) -> dict[str, Any]:
    """Time training steps of ``backbone`` in this process."""
    import statistics
    import time

    import torch

    from lemurs.bench import current_rss_mb, peak_rss_mb

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    policy = build_policy(backbone, task, robots)
    start, goal = policy.task.sample_initial(batch, torch.Generator().manual_seed(0))
    with torch.no_grad():
        target = policy.task.simulate_expert(start, goal, window - 1)
    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-3)
    rss_before = current_rss_mb()

    def step() -> None:
        optimizer.zero_grad(set_to_none=True)
        trajectory = policy.rollout(start, goal, window - 1, solver="euler")
        loss = (trajectory - target).pow(2).mean()
        loss.backward()
        optimizer.step()

    for _ in range(warmup):
        step()
    wall, cpu = [], []
    for _ in range(repeats):
        wall_start, cpu_start = time.perf_counter(), time.process_time()
        step()
        wall.append(time.perf_counter() - wall_start)
        cpu.append(time.process_time() - cpu_start)
    median = statistics.median(wall)
    row: dict[str, Any] = {
        "backbone": policy.backbone_name,
        "parameters": policy.num_parameters(),
        "j_form": policy.j_form,
        "batch": batch,
        "robots": robots,
        "window": window,
        "ms": 1000.0 * median,
        "min_ms": 1000.0 * min(wall),
        "cpu_ms": 1000.0 * statistics.median(cpu),
        "rss_before_mb": rss_before,
        "peak_rss_mb": peak_rss_mb(),
    }
    row.update(reference_columns(policy.backbone_name, batch, robots, window, row["ms"]))
    row["threads"] = torch.get_num_threads()
    if profile:
        from lemurs.bench import profile_table

        row["profile"] = f"{policy.backbone_name}, {max(repeats, 1)} steps:\n{profile_table(step, repeats)}"
    return row



def reference_columns(backbone: str, batch: int, robots: int, window: int, ms: float) -> dict[str, Any]:
    """The release's figure, the target and the speed-up over the release (batch 100, n = 4, 5 samples)."""
    reference = REFERENCE_MS.get(backbone)
    if reference is None or (batch, robots, window) != (100, 4, 5):
        return {}
    target_ms = reference[0] / TARGET_SPEEDUP
    return {
        "reference_ms": f"{reference[0]:g}-{reference[1]:g}",
        "target_ms": target_ms,
        "speedup_vs_release": reference[0] / ms,
        "meets_target": "yes" if ms <= target_ms else "NO",
    }


def measure_compiled(
    backbone: str, task: str, robots: int, batches: list[int], window: int, structure: str, threads: int, repeats: int, warmup: int,
    per_step_too: bool = False,
) -> list[dict[str, Any]]:  # fmt: skip
    """Eager and compiled training steps of ``backbone``, interleaved, for each batch size
    (``per_step_too``: also the compiled head with one call per Euler step instead of one
    compiled window, :data:`lemurs.compiled.UNROLL_MAX_STEPS`)."""
    import torch

    from lemurs.bench import peak_rss_mb
    from lemurs.benchmarks.step_timing import compiled_fell_back, eager_and_compiled, interleaved_times, training_step
    from lemurs.compiled import compiled_state

    torch.set_num_threads(threads)
    policies = eager_and_compiled(lambda compile: build_policy(backbone, task, robots, structure, compile))
    if per_step_too:
        per_step = build_policy(backbone, task, robots, structure, True)
        per_step.load_state_dict(policies["eager"].state_dict())
        compiled_state(per_step).windows = False
        policies["compiled per step"] = per_step
    rows = []
    for batch in batches:
        start, goal = policies["eager"].task.sample_initial(batch, torch.Generator().manual_seed(0))
        with torch.no_grad():
            target = policies["eager"].task.simulate_expert(start, goal, window - 1)
        steps = {mode: training_step(policy, start, goal, target) for mode, policy in policies.items()}
        times = interleaved_times(steps, repeats, warmup)
        for mode, policy in policies.items():
            row: dict[str, Any] = {
                "backbone": policy.backbone_name, "structure": structure, "mode": mode, "batch": batch,
                "robots": robots, "window": window, "ms": times[mode]["ms"], "min_ms": times[mode]["min_ms"],
                "cpu_ms": times[mode]["cpu_ms"],
            }  # fmt: skip
            if mode != "eager":
                row["speedup"] = times["eager"]["ms"] / times[mode]["ms"]
                row["compile_s"] = times[mode]["first_s"]
                row["fallback"] = compiled_fell_back(policy) or "no"
            if mode == "compiled" and per_step_too:
                row["window_speedup"] = times["compiled per step"]["ms"] / times["compiled"]["ms"]
            row.update(reference_columns(policy.backbone_name, batch, robots, window, times[mode]["ms"]))
            row.update(peak_rss_mb=peak_rss_mb(), threads=torch.get_num_threads())
            rows.append(row)
    return rows


def run(args: argparse.Namespace) -> list[dict[str, Any]]:
    from lemurs.backbones import BACKBONES
    from lemurs.tasks import TASKS

    names = [BACKBONES.resolve(name) for name in (args.backbones or BACKBONES.names())]
    task = TASKS.resolve(args.task)
    for option, value, least in (
        ("--batch", min(args.batch), 1),
        ("--robots", min(args.robots), 1),
        ("--window", args.window, 2),
        ("--repeats", args.repeats, 1),
        ("--warmup", args.warmup, 0),
    ):
        if value < least:
            raise SystemExit(f"lemurs bench backbones: {option} must be at least {least}, got {value}")
    rows = []
    for name in names:
        for robots in args.robots:
            if args.compile:
                for structure in args.structures:
                    arguments = (name, task, robots, args.batch, args.window, structure, args.threads, args.repeats, args.warmup,
                                 args.per_step_too)  # fmt: skip
                    rows += run_case(measure_compiled, arguments, f"backbone {name!r} {structure} n={robots}", args.in_process)
                continue
            for batch in args.batch:
                arguments = (name, task, robots, batch, args.window, args.threads, args.repeats, args.warmup, args.profile)
                rows.append(run_case(measure_backbone, arguments, f"backbone {name!r} n={robots} batch={batch}", args.in_process))
    for row in rows:
        profile = row.pop("profile", None)
        if profile:
            print(profile)
    print(
        "reference: the released code's 241 ms (self-attention, 1 thread), 64-79 ms (MLP), 67-75 ms (GNN), "
        f"86-92 ms (GNNSA) (2 threads) per step at batch 100, n = 4; target: {TARGET_SPEEDUP:g}x faster than the fastest of each"
    )
    return rows
