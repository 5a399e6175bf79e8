"""Eager and compiled training steps timed side by side in one process (``train-step``,
``backbones`` with ``--compile``).

Both policies start from the same weights; after the compiled one's first step (its compile
and check against eager, reported as ``compile_s``) and the warm-up, the timed steps alternate
eager, compiled, eager, … so that whatever else runs on the machine slows both alike. A step
is the window rollout (Euler), the loss against the demonstration, backward and Adam.
"""

from __future__ import annotations

import statistics
import time
from typing import Any, Callable

import torch
from torch import Tensor

Step = Callable[[], None]


def training_step(policy: Any, start: Tensor, goal: Tensor, target: Tensor, lr: float = 1e-3) -> Step:
    """One step of ``policy``: ``L = mean_b Σ ‖x(rT) − x̄(rT)‖²`` over the window, backward, Adam.

    Shapes:
        start, goal: ``[B, n, 4]``; target: ``[window, B, n, 4]`` (``target[0] = start``)
    """
    optimizer = torch.optim.Adam(policy.parameters(), lr=lr)

    def step() -> None:
        optimizer.zero_grad(set_to_none=True)
        trajectory = policy.rollout(start, goal, target.shape[0] - 1)
        loss = (trajectory[1:] - target[1:]).pow(2).sum((-1, -2)).mean()
        loss.backward()
        optimizer.step()

    return step


def interleaved_times(steps: dict[str, Step], repeats: int, warmup: int) -> dict[str, dict[str, float]]:
    """Median and minimum ms per step of each variant, timed in turn; ``first_s``: the first call
    (for a compiled variant: compile, check against eager and one step).

    Also ``cpu_ms``: the median CPU time of this process per step (on a shared machine it stays
    close to an idle machine's wall time at one thread).
    """
    result: dict[str, dict[str, Any]] = {}
    for name, step in steps.items():
        begin = time.perf_counter()
        step()
        result[name] = {"first_s": time.perf_counter() - begin, "wall": [], "cpu": []}
    for _ in range(warmup):
        for step in steps.values():
            step()
    for _ in range(repeats):
        for name, step in steps.items():
            wall, cpu = time.perf_counter(), time.process_time()
            step()
            result[name]["wall"].append(time.perf_counter() - wall)
            result[name]["cpu"].append(time.process_time() - cpu)
    return {
        name: {
            "ms": 1000.0 * statistics.median(times["wall"]),
            "min_ms": 1000.0 * min(times["wall"]),
            "cpu_ms": 1000.0 * statistics.median(times["cpu"]),
            "first_s": times["first_s"],
        }
        for name, times in result.items()
    }


def eager_and_compiled(build: Callable[..., Any]) -> dict[str, Any]:
    """``{"eager": policy, "compiled": the same weights with compile=True}`` from ``build(compile=...)``."""
    torch.manual_seed(0)
    eager = build(compile=False)
    fast = build(compile=True)
    fast.load_state_dict(eager.state_dict())
    return {"eager": eager, "compiled": fast}


def compiled_fell_back(policy: Any) -> str | None:
    """Why a ``compile=True`` policy runs eager (``None``: it runs compiled)."""
    from lemurs.compiled import compiled_state

    return compiled_state(policy).fallback
