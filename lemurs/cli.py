"""The ``lemurs`` command: a thin dispatcher over verbs that are plain Python functions.

``fit``, ``validate`` and ``test`` go to the LightningCLI in :mod:`lemurs.training`; every
other verb lives in its own module and is imported only when used, so ``lemurs --help``
stays fast.
"""

from __future__ import annotations

import atexit
import gc
import importlib
import os
import sys
from typing import Sequence

# verb -> ("module:function", one-line help). Each function takes ``argv`` (the
# arguments after the verb) and returns a process exit code.
VERBS: dict[str, tuple[str, str]] = {
    "generate": ("lemurs.data:generate_main", "generate (or reuse) a cached demonstration dataset"),
    "cache": ("lemurs.data.cache:main", "list the dataset cache with sizes, or clear it (all, or by --task/--robots)"),
    "fit": ("lemurs.training:cli_main", "train a policy (LightningCLI; --help for every option)"),
    "validate": ("lemurs.training:cli_main", "validate a checkpoint on the evaluation windows"),
    "test": ("lemurs.training:cli_main", "test a checkpoint on the evaluation windows"),
    "finetune": ("lemurs.training.finetune:main", "tune a trained policy on its own 10 s closed loop (distance to the goals, pair hinge)"),
    "evaluate": ("lemurs.studies.evaluate_cli:main", "closed-loop evaluation of a checkpoint over team sizes (or --scalability SWEEP_DIR)"),
    "sweep": ("lemurs.studies.sweep.cli:main", "run a grid of tasks x backbones x seeds x overrides"),
    "compare": ("lemurs.studies.compare:main", "learning curves and tables from a sweep directory"),
    "bench": ("lemurs.bench:main", "speed and closed-loop benchmarks: a table and JSON (lemurs bench --help lists the suites)"),
    "list": ("lemurs.cli:list_main", "list registered tasks and backbones"),
}


def list_main(argv: Sequence[str]) -> int:
    """``lemurs list``: the registered tasks and backbones."""
    from lemurs.backbones import BACKBONES
    from lemurs.tasks import list_tasks

    print("tasks:     " + ", ".join(list_tasks()))
    names = []
    for name in BACKBONES.names():
        aliases = sorted(a for a, k in BACKBONES.aliases().items() if k == name)
        names.append(name + (f" (alias {', '.join(aliases)})" if aliases else ""))
    print("backbones: " + ", ".join(names))
    return 0


def _usage() -> str:
    width = max(map(len, VERBS))
    lines = ["usage: lemurs VERB [options]", "", "verbs:"]
    lines += [f"  {verb:<{width}}  {help_}" for verb, (_, help_) in VERBS.items()]
    lines += ["", "Run 'lemurs VERB --help' for the options of one verb."]
    return "\n".join(lines)


def _exit_quickly() -> None:
    """Leave the objects alive at exit to the operating system: the interpreter's last garbage
    collection over torch's and Lightning's half a million objects costs seconds (measured 9 s
    against 1.2 s on a loaded 2-core machine). Registered first, so it runs after every other
    exit handler."""
    global _EXIT_REGISTERED
    if not _EXIT_REGISTERED:
        atexit.register(gc.freeze)
        _EXIT_REGISTERED = True


_EXIT_REGISTERED = False


def main(argv: Sequence[str] | None = None) -> int:
    """``lemurs VERB ARGS``: the verb's exit code; a verb stopped by SIGTERM or Ctrl-C
    (:mod:`lemurs.stopping`) exits with 128 + the signal's number."""
    from lemurs import stopping

    _exit_quickly()
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv:  # no verb: the usage, as an error (exit 2, like any command missing its argument)
        print(_usage(), file=sys.stderr)
        return 2
    if argv[0] in {"-h", "--help", "help"}:
        print(_usage())
        return 0
    verb, rest = argv[0], argv[1:]
    if verb not in VERBS:
        print(f"lemurs: unknown verb {verb!r}; valid verbs: {', '.join(VERBS)}", file=sys.stderr)
        return 2
    target, _ = VERBS[verb]
    module_name, function_name = target.split(":")
    if module_name == "lemurs.training":
        rest = [verb, *rest]  # LightningCLI takes the subcommand itself
    try:
        with stopping.stop_on_signals():
            function = getattr(importlib.import_module(module_name), function_name)
            code = function(rest)
    except stopping.RunStopped as stopped:
        print(f"lemurs {verb}: {stopped}", file=sys.stderr)
        return stopped.exit_code
    except BrokenPipeError:  # e.g. `lemurs sweep SPEC --dry-run | head`
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    return int(code or 0)


if __name__ == "__main__":
    raise SystemExit(main())
