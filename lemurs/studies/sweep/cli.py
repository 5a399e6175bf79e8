"""``lemurs sweep SPEC``: the command line of :func:`lemurs.studies.sweep.run_sweep`."""

from __future__ import annotations

import signal
import sys
from typing import Sequence

from lemurs.stopping import exit_code
from lemurs.studies.sweep.errors import SweepError, SweepSpecError
from lemurs.studies.sweep.index import STATUSES
from lemurs.studies.sweep.runner import run_sweep
from lemurs.verb_parser import VerbParser, parse_or_exit_code


def build_parser() -> VerbParser:
    """The parser of ``lemurs sweep``."""
    parser = VerbParser(
        prog="lemurs sweep",
        one_line_errors=False,
        description="Run a grid of `lemurs fit` runs (tasks x backbones x seeds x overrides) from a sweep spec.",
        epilog="Example: lemurs sweep configs/sweeps/results_comparison.yaml --jobs 2; "
        "then lemurs compare sweeps/results_comparison",
    )
    parser.add_argument("spec", help="sweep spec YAML (see configs/sweeps/)")
    parser.add_argument("--sweep-dir", help="where runs, logs and the index go (default sweeps/<name>)")
    parser.add_argument("--jobs", type=int, help="parallel runs (default: the spec's 'jobs' or 1)")
    parser.add_argument("--launcher", choices=("local", "ray"), default="local", help="local processes or Ray tasks")
    parser.add_argument("--ray-address", help="address of an existing Ray cluster (default $RAY_ADDRESS or auto)")
    parser.add_argument("--ray-cpus-per-run", type=float, default=1.0, help="CPUs Ray reserves for each run")
    parser.add_argument("--dry-run", action="store_true", help="check every run's options as lemurs fit will, list the runs and their commands; run nothing")
    parser.add_argument("--rerun-failed", action="store_true", help="rerun runs that failed before")
    parser.add_argument("--export-wandb", metavar="FILE", help="write the grid as a wandb sweep config and exit")
    parser.add_argument("--only", metavar="NAME_GLOB", action="append", help="run only runs whose name matches (repeatable)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``lemurs sweep``: exit 0 when every run completed, 1 when some failed, 2 for a bad spec or
    launcher, 128 + the signal's number when SIGTERM (143) or Ctrl-C (130) stopped it."""
    args, code = parse_or_exit_code(build_parser(), argv)
    if code is not None:
        return code
    try:
        result = run_sweep(
            args.spec,
            sweep_dir=args.sweep_dir,
            jobs=args.jobs,
            launcher=args.launcher,
            ray_address=args.ray_address,
            ray_cpus_per_run=args.ray_cpus_per_run,
            dry_run=args.dry_run,
            rerun_failed=args.rerun_failed,
            export_wandb=args.export_wandb,
            only=args.only,
            progress=not args.no_progress,
        )
    except (SweepSpecError, SweepError) as error:
        print(f"lemurs sweep: error: {error}", file=sys.stderr)
        return 2
    if result.exported is not None:
        print(f"wrote wandb sweep config {result.exported}; start it with: wandb sweep {result.exported}")
        return 0
    if result.dry_run:
        return 0
    counts = result.counts
    print(
        f"sweep {result.sweep_dir}: "
        + ", ".join(f"{counts[s]} {s}" for s in STATUSES if counts.get(s))
        + f"; index: {result.sweep_dir / 'index.json'}"
    )
    if result.interrupted:
        return exit_code(result.stopped_by or signal.SIGINT)
    return 1 if counts.get("failed") or counts.get("interrupted") else 0


if __name__ == "__main__":
    raise SystemExit(main())
