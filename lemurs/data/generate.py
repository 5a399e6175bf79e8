"""``lemurs generate``: generate (or reuse) a cached demonstration dataset and print its metrics."""

from __future__ import annotations

import sys
import time
from typing import Sequence

from lemurs.data.cache import usage_line
from lemurs.data.dataset import DatasetCacheError, dataset_config, generate_dataset
from lemurs.registry import UnknownNameError
from lemurs.verb_parser import VerbParser, parse_or_exit_code

__all__ = ["build_parser", "generate_main"]


def build_parser() -> VerbParser:
    """The parser of ``lemurs generate``."""
    parser = VerbParser(
        prog="lemurs generate",
        one_line_errors=False,
        description="Generate (or reuse) a cached demonstration dataset and print its metrics.",
    )
    parser.add_argument("--task", required=True, help="task name (see `lemurs list`)")
    parser.add_argument("--robots", type=int, default=4, help="team size (default 4)")
    parser.add_argument("--trajectories", type=int, default=400, help="trajectories per split (default 400)")
    parser.add_argument("--samples", type=int, default=250, help="samples per trajectory (default 250)")
    parser.add_argument("--seed", type=int, default=0, help="dataset seed (default 0)")
    parser.add_argument("--variant", default="release", help="expert variant: release (default) or paper")
    parser.add_argument("--step", type=float, default=0.04, help="Euler step in seconds (default 0.04)")
    parser.add_argument("--out", default=None, help="cache directory (default $LEMURS_DATA_DIR or ~/.cache/lemurs/datasets)")
    parser.add_argument("--plot", default=None, metavar="FILE.png", help="plot the first training trajectory")
    parser.add_argument("--regenerate", action="store_true", help="replace an existing (or corrupt) entry")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def generate_main(argv: Sequence[str] | None = None) -> int:
    """``lemurs generate``: returns 0 on success, 2 for bad arguments, 1 for a corrupt cache."""
    args, code = parse_or_exit_code(build_parser(), argv)
    if code is not None:  # --help (0), or the usage error printed (2)
        return code
    try:
        dataset_config(args.task, args.robots, args.trajectories, args.samples, args.seed, args.variant, args.step)
    except (UnknownNameError, ValueError) as error:
        print(f"lemurs generate: error: {error}", file=sys.stderr)
        return 2
    started = time.perf_counter()
    try:
        dataset = generate_dataset(
            args.task,
            robots=args.robots,
            trajectories=args.trajectories,
            samples=args.samples,
            seed=args.seed,
            variant=args.variant,
            step=args.step,
            cache_dir=args.out,
            progress=not args.quiet,
            regenerate=args.regenerate,
        )
    except DatasetCacheError as error:
        print(f"lemurs generate: error: {error}", file=sys.stderr)
        return 1
    elapsed = time.perf_counter() - started
    generation = float(dataset.metadata.get("generation_seconds", float("nan")))
    print(f"dataset: {dataset.path}")
    print(f"  {usage_line(dataset.path)}")
    print(
        f"  train {list(dataset.train.shape)}, evaluation {list(dataset.evaluation.shape)} "
        f"(ready in {elapsed:.2f} s; generated {dataset.metadata.get('created')} in {generation:.2f} s)"
    )
    for split, metrics in dataset.metadata.get("metrics", {}).items():
        print(
            f"  {split:<10} final distance to goal mean {metrics['final_distance_mean']:.4f} m, "
            f"max {metrics['final_distance_max']:.4f} m; min inter-robot distance "
            f"{metrics['min_inter_robot_distance']:.4f} m"
        )
    if args.plot:
        from lemurs.plotting import plot_trajectories

        config = dataset.config
        plot_trajectories(
            dataset.train[0],
            dataset.train_goal[0],
            args.plot,
            title=f"{config['task']} ({config['variant']} expert), n = {config['robots']}",
        )
        print(f"plot: {args.plot}")
    return 0
