"""What a run says before its first step: the torch threads it uses and what it compiles.

* :func:`team_sizes` — the team sizes a ``lemurs fit | validate | test`` config works on
  (``data.robots``, ``data.mixed_robots``, ``model.closed_loop_robots`` and, in a fit with a
  tuning stage, ``tuning.robots``); :func:`lemurs.threads.use_threads` picks the threads from them.
* :func:`compile_note` — with ``model.compile``, the graphs the first steps compile and about
  how long that takes on a cold cache, printed before any of it starts.
"""

from __future__ import annotations

import math
import sys
from typing import Any

from lemurs.compiled import use_inductor_cache
from lemurs.threads import MANY_ROBOTS, use_threads

__all__ = ["COLD_COMPILE_S", "THREADS_HELP", "announce_start", "compile_note", "team_sizes"]

#: ``--threads`` of ``lemurs fit | validate | test``.
THREADS_HELP = (
    f"torch threads (default: chosen from the team sizes, one for teams under {MANY_ROBOTS} robots; "
    "OMP_NUM_THREADS when set)"
)

#: A cold compile of one graph of the head, in seconds, on one core of the project's 2-core
#: machine: 60-230 s by backbone, task and team size (docs/benchmarks.md); the middle of that.
COLD_COMPILE_S = 120


def _sizes(value: Any) -> list[int]:
    return [int(size) for size in (value or [])]


def team_sizes(config: Any, subcommand: str) -> list[int]:
    """The team sizes a run of ``config`` (a ``lemurs fit`` namespace) works on, ascending."""
    sizes = {int(config.data.robots)} | set(_sizes(config.data.get("mixed_robots")))
    sizes |= set(_sizes(config.model.get("closed_loop_robots")))
    tuning = config.get("tuning")
    if subcommand == "fit" and tuning is not None and (tuning.get("steps") or 0) > 0:
        sizes |= set(_sizes(tuning.get("robots")))
    return sorted(sizes)


def _listed(sizes: list[int]) -> str:
    words = [str(size) for size in sizes]
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " and " + words[-1]


def compile_note(config: Any, subcommand: str) -> str | None:
    """The line a run with ``model.compile`` prints before it starts (``None`` without compile).

    Graphs are static (:mod:`lemurs.compiled`): a fit compiles one training window per team
    size it trains on, and every run one no-grad graph per closed-loop validation size.
    """
    if not config.model.get("compile"):
        return None
    trained = sorted({int(config.data.robots)} | set(_sizes(config.data.get("mixed_robots"))))
    validated = _sizes(config.model.get("closed_loop_robots"))
    parts, graphs = [], 0
    if subcommand == "fit":
        parts.append(f"the training window{'s' if len(trained) > 1 else ''} of teams of {_listed(trained)}")
        graphs += len(trained)
    if validated:
        parts.append(f"the closed-loop validation at {_listed(validated)} robots")
        graphs += len(validated)
    if not parts:
        parts.append(f"the evaluation windows of teams of {_listed(trained)}")
        graphs += len(trained)
    minutes = max(1, math.ceil(graphs * COLD_COMPILE_S / 60))
    cache = use_inductor_cache()
    return (
        f"model.compile: compiling {' and '.join(parts)} ({graphs} graph{'s' if graphs > 1 else ''}; first time about "
        f"{minutes} min on one core, cached in {cache} for later runs, which take seconds); --model.compile false runs eager"
    )


def announce_start(config: Any, subcommand: str, printing: bool = True) -> None:
    """Set the run's torch threads (:func:`lemurs.threads.use_threads`) and, with ``printing``,
    say so and print :func:`compile_note`."""
    prog = f"lemurs {subcommand}"
    use_threads(config.get("threads"), team_sizes(config, subcommand), prog=prog, quiet=not printing)
    note = compile_note(config, subcommand)
    if note is not None and printing:
        print(f"{prog}: {note}", file=sys.stderr, flush=True)
