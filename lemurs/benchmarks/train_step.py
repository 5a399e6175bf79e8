"""One training step: the window rollout (Euler, method §4), the loss, backward and Adam.

Exactly what :meth:`lemurs.training.LemursModule.training_step` computes, timed on batches of
expert windows (default: 100 and 200 windows of 5 samples, n = 4, self-attention, fixed
swapping). ``--compile`` times the compiled head (``model.compile: true``) beside eager in the
same process, steps interleaved, with ``speedup`` (eager ms / compiled ms) and the compile
time (``compile_s``: the first step, with the check against eager) reported separately;
``--structures`` and ``--robots`` take several values. ``--lightning`` adds rows timed inside a Lightning ``Trainer`` (the per-step cost
``lemurs fit`` really pays: loop hooks, logging, the divergence checks). Each case runs in a
fresh ``spawn`` subprocess so that the peak RSS figures do not mix. Reference: the paper's
released code takes about 64–92 ms per step at batch 100 for the baselines.
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings
from typing import Any

from lemurs.bench import run_case


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--batch", type=int, nargs="+", default=[100, 200], help="windows per batch (default 100 200)")
    parser.add_argument("--window", type=int, default=5, help="samples per window (default 5)")
    parser.add_argument("--robots", type=int, nargs="+", default=[4], help="team sizes (default 4)")
    parser.add_argument("--backbones", nargs="+", default=["self_attention"], help="backbones (default self_attention)")
    parser.add_argument("--structures", nargs="+", default=["matched"], help="head structures (default matched)")
    parser.add_argument("--compile", action="store_true", help="also time the compiled head, interleaved with eager")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps before timing (default 2)")
    parser.add_argument("--task", default="fixed_swapping", help="task (default fixed_swapping)")
    parser.add_argument("--solver", default="euler", help="ODE solver (default euler)")
    parser.add_argument("--lightning", action="store_true", help="also time the step inside a Lightning Trainer")
    parser.add_argument("--in-process", action="store_true", help="run every case in this process (RSS accumulates)")


def expert_windows(task_name: str, robots: int, batch: int, window: int, seed: int = 0) -> dict[str, Any]:
    """A batch of ``batch`` windows cut at random times from expert trajectories of 250 samples.

    Shapes:
        returns ``{"trajectory": [window, batch, robots, 4], "goal": [batch, robots, 4]}``
    """
    import torch

    from lemurs.tasks import create_task

    task = create_task(task_name, robots=robots)
    generator = torch.Generator().manual_seed(seed)
    state, goal = task.sample_initial(batch, generator)
    trajectory = task.simulate_expert(state, goal, steps=task.samples - 1)  # [K, batch, n, 4]
    start = torch.randint(0, task.samples - window + 1, (batch,), generator=generator)
    time_index = start[None, :] + torch.arange(window)[:, None]  # [window, batch]
    windows = trajectory[time_index, torch.arange(batch)[None, :]]
    return {"trajectory": windows.contiguous(), "goal": goal}


def _module(backbone: str, task: str, robots: int, solver: str, structure: str = "matched", compile: bool = False) -> Any:
    import torch

    from lemurs.training import LemursModule

    torch.manual_seed(0)
    return LemursModule(backbone=backbone, task=task, robots=robots, solver=solver, structure=structure, compile=compile)


def measure_pair(
    backbone: str, task: str, robots: int, batches: list[int], window: int, solver: str, structure: str,
    threads: int, repeats: int, warmup: int,
) -> list[dict[str, Any]]:  # fmt: skip
    """Eager and compiled ``compute_loss`` + ``backward`` + ``Adam.step``, interleaved in this
    process, for each batch size (one compiled graph serves them all: dynamic shapes)."""
    import torch

    from lemurs.bench import current_rss_mb, peak_rss_mb
    from lemurs.benchmarks.step_timing import compiled_fell_back, interleaved_times

    torch.set_num_threads(threads)
    modules = {mode: _module(backbone, task, robots, solver, structure, mode == "compiled") for mode in ("eager", "compiled")}
    modules["compiled"].load_state_dict(modules["eager"].state_dict())
    rows = []
    for batch in batches:
        windows = expert_windows(task, robots, batch, window)
        rss_before = current_rss_mb()

        def step_of(module: Any):
            optimizer = module.configure_optimizers()

            def step() -> None:
                loss, _ = module.compute_loss(windows)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()

            return step

        times = interleaved_times({mode: step_of(module) for mode, module in modules.items()}, repeats, warmup)
        for mode, module in modules.items():
            median = times[mode]["ms"] / 1000.0
            row = _row(mode, backbone, task, robots, batch, window, solver, median, [times[mode]["min_ms"] / 1000.0],
                       rss_before, peak_rss_mb(), module)  # fmt: skip
            row["structure"] = structure
            row["cpu_ms"] = times[mode]["cpu_ms"]
            if mode == "compiled":
                row["speedup"] = times["eager"]["ms"] / times["compiled"]["ms"]
                row["compile_s"] = times["compiled"]["first_s"]
                row["fallback"] = compiled_fell_back(module.policy) or "no"
            rows.append(row)
    return rows


def measure_eager(
    backbone: str, task: str, robots: int, batch: int, window: int, solver: str, threads: int, repeats: int
) -> dict[str, Any]:
    """Median time of ``compute_loss`` + ``backward`` + ``Adam.step`` in this process."""
    import torch

    from lemurs.bench import current_rss_mb, median_time, peak_rss_mb

    torch.set_num_threads(threads)
    windows = expert_windows(task, robots, batch, window)
    module = _module(backbone, task, robots, solver)
    optimizer = module.configure_optimizers()
    rss_before = current_rss_mb()

    def step() -> None:
        loss, _ = module.compute_loss(windows)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    median, times = median_time(step, repeats=repeats, warmup=2)
    return _row("eager", backbone, task, robots, batch, window, solver, median, times, rss_before, peak_rss_mb(), module)


def measure_lightning(
    backbone: str, task: str, robots: int, batch: int, window: int, solver: str, threads: int, repeats: int
) -> dict[str, Any]:
    """Median per-step time inside ``Trainer.fit`` (hooks, logging and checks included)."""
    import lightning.pytorch as pl
    import torch

    from lemurs.bench import current_rss_mb, peak_rss_mb

    torch.set_num_threads(threads)
    windows = expert_windows(task, robots, batch, window)
    module = _module(backbone, task, robots, solver)
    warmup = 2

    class StepTimer(pl.Callback):
        def __init__(self) -> None:
            self.times: list[float] = []
            self._start = 0.0

        def on_train_batch_start(self, trainer: Any, pl_module: Any, batch: Any, batch_idx: int) -> None:
            self._start = time.perf_counter()

        def on_train_batch_end(self, trainer: Any, pl_module: Any, outputs: Any, batch: Any, batch_idx: int) -> None:
            self.times.append(time.perf_counter() - self._start)

    class Repeat(torch.utils.data.IterableDataset):
        def __iter__(self):
            while True:
                yield windows

    timer = StepTimer()
    trainer = pl.Trainer(
        max_steps=warmup + repeats,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        inference_mode=False,
        limit_val_batches=0,
        accelerator="cpu",
        devices=1,
        callbacks=[timer],
    )
    rss_before = current_rss_mb()
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*no `val_dataloader`")  # training steps only
        trainer.fit(module, train_dataloaders=torch.utils.data.DataLoader(Repeat(), batch_size=None))
    times = timer.times[warmup:]
    median = statistics.median(times)
    return _row("lightning", backbone, task, robots, batch, window, solver, median, times, rss_before, peak_rss_mb(), module)


def _row(mode: str, backbone: str, task: str, robots: int, batch: int, window: int, solver: str, median: float,
         times: list[float], rss_before: float, peak: float, module: Any) -> dict[str, Any]:  # fmt: skip
    import torch

    return {
        "mode": mode,
        "backbone": backbone,
        "task": task,
        "robots": robots,
        "batch": batch,
        "window": window,
        "solver": solver,
        "ms": 1000.0 * median,
        "min_ms": 1000.0 * min(times),
        "windows_per_s": batch / median,
        "parameters": module.policy.num_parameters(),
        "rss_before_mb": rss_before,
        "peak_rss_mb": peak,
        "threads": torch.get_num_threads(),
    }


MEASURES = {"eager": measure_eager, "lightning": measure_lightning}



def run(args: argparse.Namespace) -> list[dict[str, Any]]:
    from lemurs.backbones import BACKBONES
    from lemurs.tasks import TASKS

    task = TASKS.resolve(args.task)
    modes = ([] if args.compile else ["eager"]) + (["lightning"] if args.lightning else [])  # --compile times eager itself
    rows = []
    for backbone in [BACKBONES.resolve(name) for name in args.backbones]:
        for robots in args.robots:
            if args.compile:
                for structure in args.structures:
                    arguments = (backbone, task, robots, args.batch, args.window, args.solver, structure,
                                 args.threads, args.repeats, args.warmup)  # fmt: skip
                    label = f"train-step {backbone} {structure} n={robots} (eager and compiled)"
                    rows += run_case(measure_pair, arguments, label, args.in_process)
            for batch in args.batch:
                for mode in modes:
                    arguments = (backbone, task, robots, batch, args.window, args.solver, args.threads, args.repeats)
                    label = f"train-step {backbone} batch={batch} ({mode})"
                    rows.append(run_case(MEASURES[mode], arguments, label, args.in_process))
    return rows
