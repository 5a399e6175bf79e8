"""``lemurs bench SUITE``: benchmarks that print a table and write JSON.

Every suite is a module in :mod:`lemurs.benchmarks` with ``add_arguments(parser)`` and
``run(args) -> list[dict]``; rows are printed as a table and written, with the machine
description, to ``--json`` (default ``outputs/bench-SUITE.json``, an ignored folder). Timings are medians over
``--repeats`` runs. The number of torch threads is fixed by ``--threads`` and reported.
"""

from __future__ import annotations

import importlib
import json
import os
import platform
import resource
import statistics
import sys
import time
from typing import Any, Callable, Sequence

from lemurs.files import atomic_write_text
from lemurs.studies.tables import format_table
from lemurs.verb_parser import VerbParser, parse_or_exit_code

SUITES: dict[str, str] = {
    "datagen": "lemurs.benchmarks.datagen",
    "train-step": "lemurs.benchmarks.train_step",
    "rollout": "lemurs.benchmarks.rollout",
    "backbones": "lemurs.benchmarks.backbones",
    "evaluate": "lemurs.benchmarks.evaluate",
    "closed-loop": "lemurs.benchmarks.closed_loop",
    "euler-energy": "lemurs.benchmarks.euler_energy",
    "expert-terms": "lemurs.benchmarks.expert_terms",
    "finetune": "lemurs.benchmarks.finetune",
}


def median_time(function: Callable[[], Any], repeats: int = 5, warmup: int = 1) -> tuple[float, list[float]]:
    """Median wall time in seconds of ``function()`` over ``repeats`` runs (after ``warmup``)."""
    for _ in range(warmup):
        function()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return statistics.median(times), times


def profile_table(function: Callable[[], Any], calls: int = 1, rows: int = 20) -> str:
    """Where ``calls`` runs of ``function()`` spend their time: ``torch.profiler`` operators by
    self CPU time, the top ``rows``."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as profiler:
        for _ in range(max(calls, 1)):
            function()
    return profiler.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows)


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, in MiB (Linux reports KiB)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 1024.0 if sys.platform != "darwin" else peak / 2**20


def current_rss_mb() -> float:
    try:
        with open("/proc/self/statm") as handle:
            pages = int(handle.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:  # not Linux
        return float("nan")


def _case_child(queue: Any, function: Callable[..., dict], arguments: tuple[Any, ...]) -> None:
    try:
        queue.put(("ok", function(*arguments)))
    except BaseException as error:  # report, do not hang the parent
        queue.put(("error", f"{type(error).__name__}: {error}"))


def run_case(function: Callable[..., dict], arguments: tuple[Any, ...], label: str, in_process: bool = False) -> dict:
    """``function(*arguments)`` in a fresh spawned process, so each case's peak memory and
    thread settings are its own (``in_process=True`` runs it here instead).

    ``function`` must be importable at module level (it is pickled by reference).
    """
    if in_process:
        return function(*arguments)
    import multiprocessing

    context = multiprocessing.get_context("spawn")
    queue = context.Queue()
    process = context.Process(target=_case_child, args=(queue, function, arguments))
    process.start()
    status, payload = queue.get()
    process.join()
    if status != "ok":
        raise RuntimeError(f"benchmark case {label} failed: {payload}")
    return payload


def machine() -> dict[str, Any]:
    import torch

    return {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "cpus": os.cpu_count(),
        "processor": platform.processor() or platform.machine(),
    }


def default_json_path(suite: str) -> str:
    """Where a suite's JSON goes without ``--json``: ``outputs/bench-SUITE.json``."""
    return os.path.join("outputs", f"bench-{suite}.json")


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0].startswith("-"):
        print("usage: lemurs bench SUITE [options]\n\nsuites: " + ", ".join(SUITES))
        return 0 if argv and argv[0] in {"-h", "--help"} else 2
    name = argv[0]
    if name not in SUITES:
        print(f"lemurs bench: unknown suite {name!r}; valid suites: {', '.join(SUITES)}", file=sys.stderr)
        return 2
    module = importlib.import_module(SUITES[name])
    parser = VerbParser(prog=f"lemurs bench {name}", description=module.__doc__, one_line_errors=False)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per case (median)")
    parser.add_argument("--json", default=None, help=f"output JSON path (default {default_json_path(name)})")
    module.add_arguments(parser)
    args, code = parse_or_exit_code(parser, argv[1:])
    if code is not None:
        return code
    import torch

    torch.set_num_threads(args.threads)
    rows = module.run(args)
    print(format_table(rows))
    path = args.json or default_json_path(name)
    atomic_write_text(path, json.dumps({"suite": name, "machine": machine(), "repeats": args.repeats, "rows": rows}, indent=2))
    print(f"\nwrote {path} (torch threads: {torch.get_num_threads()}, medians of {args.repeats} runs)")
    return 0
