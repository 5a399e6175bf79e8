"""How many torch threads a command uses: chosen from the team sizes of its work.

The head's work on small teams is thousands of small operations whose cost is their dispatch:
a second thread only spins, and on a busy machine it makes a rollout many times slower (the
time-varying example's 10-trial evaluation at n = 4 on the 2-core machine: 118 s with torch's
default threads against 4.3 s with one). Only teams of thousands of robots have tensors big
enough to share; :data:`MANY_ROBOTS` is set conservatively there. So
:func:`choose_threads` takes, in this order:

1. ``--threads N`` when given;
2. inside a sweep run, :func:`threads_for` the team sizes, at most the run's share of the
   cores (``LEMURS_MAX_THREADS``, which the sweep's launcher sets);
3. ``OMP_NUM_THREADS`` when the user set it;
4. :func:`threads_for` the team sizes: one thread for teams under :data:`MANY_ROBOTS`
   robots, every available core from there on.

:func:`use_threads` applies the choice and prints it once per process, e.g. ``using 1 torch
thread (teams of ≤ 64 robots); --threads to change``.
"""

from __future__ import annotations

import os
import sys
from typing import Iterable

__all__ = ["MANY_ROBOTS", "MAX_THREADS_ENVIRONMENT", "available_cores", "choose_threads", "threads_for", "use_threads"]

#: Teams of at least this many robots get more than one thread.
MANY_ROBOTS = 4096
#: The most threads one sweep run may use (its share of the cores), set by the sweep's launcher.
MAX_THREADS_ENVIRONMENT = "LEMURS_MAX_THREADS"

_printed = False


def available_cores() -> int:
    """The cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def threads_for(robots: Iterable[int], cores: int | None = None) -> int:
    """Torch threads for work on teams of ``robots``: 1 unless the largest has at least
    :data:`MANY_ROBOTS` robots, then ``cores`` (default: every available core)."""
    largest = max((int(n) for n in robots), default=0)
    if largest < MANY_ROBOTS:
        return 1
    return max(1, available_cores() if cores is None else int(cores))


def _positive(name: str) -> int | None:
    value = os.environ.get(name, "").strip()
    try:
        number = int(value)
    except ValueError:
        return None
    return number if number >= 1 else None


def choose_threads(requested: int | None, robots: Iterable[int]) -> tuple[int, str]:
    """``(threads, why)`` for work on teams of ``robots`` (the order of the module docstring).

    Raises ``ValueError`` for a ``requested`` count below 1."""
    if requested is not None:
        if isinstance(requested, bool) or int(requested) < 1:
            raise ValueError(f"--threads must be at least 1, got {requested}")
        return int(requested), "--threads"
    sizes = [int(n) for n in robots]
    teams = f"teams of ≤ {max(sizes)} robots" if sizes else "no team size given"
    limit = _positive(MAX_THREADS_ENVIRONMENT)
    if limit is not None:
        return min(limit, threads_for(sizes, limit)), f"{teams}; at most {limit} in this sweep run"
    user = _positive("OMP_NUM_THREADS")
    if user is not None:
        return user, f"OMP_NUM_THREADS={user}"
    return threads_for(sizes), teams


def use_threads(requested: int | None, robots: Iterable[int], prog: str = "lemurs", quiet: bool = False) -> int:
    """Set torch's thread count by :func:`choose_threads` and say so once per process (unless
    ``quiet``); the count."""
    global _printed
    import torch

    threads, why = choose_threads(requested, robots)
    torch.set_num_threads(threads)
    if not _printed and not quiet:
        plural = "" if threads == 1 else "s"
        print(f"{prog}: using {threads} torch thread{plural} ({why}); --threads to change", file=sys.stderr, flush=True)
        _printed = True
    return threads
