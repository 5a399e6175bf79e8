"""``lemurs evaluate``: the command line of :func:`lemurs.studies.evaluate.evaluate` and of the
scalability study (``--scalability SWEEP_DIR``, :func:`lemurs.studies.scalability.scalability`)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Sequence

import yaml

from lemurs.checkpoints import CheckpointError
from lemurs.registry import UnknownNameError
from lemurs.studies.evaluate import DEFAULT_ROBOTS, REPORT_JSON, REPORT_MARKDOWN, evaluate
from lemurs.studies.evaluation_inputs import EvaluationError
from lemurs.studies.evaluation_report import format_markdown
from lemurs.studies.metrics import DEFAULT_COLLISION_DISTANCE, DEFAULT_GOAL_TOLERANCE, GOAL_REFERENCES
from lemurs.threads import MANY_ROBOTS, use_threads
from lemurs.verb_parser import VerbParser, parse_or_exit_code


def build_parser() -> VerbParser:
    """The parser of ``lemurs evaluate``."""
    parser = VerbParser(
        prog="lemurs evaluate",
        description="Closed-loop evaluation of a checkpoint over team sizes (expert vs learned), "
        "or of every run of a sweep with --scalability. A new evaluation never overwrites an earlier one: "
        "the default folder <run_dir>/evaluation is numbered evaluation-2, ... when taken, and an --out "
        "folder that holds an evaluation is refused unless --overwrite.",
    )
    parser.add_argument("checkpoint", nargs="?", help="checkpoint file (lemurs fit's checkpoints/best.ckpt, or save_policy's), or a run directory (its checkpoints/tuned.ckpt where the run was tuned, else best.ckpt)")
    parser.add_argument("--scalability", metavar="SWEEP_DIR", help="evaluate every run of a sweep and plot test loss / n (paper Fig. 3)")
    parser.add_argument("--robots", type=int, nargs="+", default=None, metavar="N", help="team sizes, checked before any work (default 4 12 32 64 128, with --scalability 4 8 16 32 64; a fixed-size backbone: its training size)")
    parser.add_argument("--trials", type=int, default=10, help="rollouts per team size (default 10)")
    parser.add_argument("--horizon", type=float, default=None, metavar="SECONDS", help="simulated time (default the task's K*T = 10 s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the evaluation starts (default 0)")
    parser.add_argument("--task", default=None, help="fail unless the checkpoint was trained on this task")
    parser.add_argument("--out", default=None, metavar="DIR", help="output folder (default <run_dir>/evaluation, numbered evaluation-2, ... if taken); one that holds an evaluation is refused unless --overwrite")
    parser.add_argument("--overwrite", action="store_true", help="replace the evaluation already in --out (or in the default folder)")
    parser.add_argument("--plots", action="store_true", help="trajectory PNGs (expert | learned), energy and attention pictures")
    parser.add_argument("--gif", action="store_true", help="animated GIF of the rollouts")
    parser.add_argument("--plot-robots", "--plot_robots", dest="plot_robots", type=int, nargs="+", default=None, metavar="N", help="team sizes of the pictures (default 4 12; a fixed-size backbone: its training size)")
    parser.add_argument("--collision-distance", "--collision_distance", dest="collision_distance", type=float, default=DEFAULT_COLLISION_DISTANCE, metavar="M", help=f"close-pair distance in metres (default {DEFAULT_COLLISION_DISTANCE})")
    parser.add_argument("--goal-tolerance", "--goal_tolerance", dest="goal_tolerance", type=float, default=DEFAULT_GOAL_TOLERANCE, metavar="M", help=f"goal-reached tolerance in metres (default {DEFAULT_GOAL_TOLERANCE})")
    parser.add_argument("--goal-reference", "--goal_reference", dest="goal_reference", choices=GOAL_REFERENCES, default="auto", help="goal of 'goal reached': each robot's, the team centroid's, or auto (centroid for a shared goal such as flocking's origin)")
    parser.add_argument("--checkpoint-name", "--checkpoint_name", dest="checkpoint_name", default="best", help="scalability: which checkpoint of each run (default best)")
    parser.add_argument("--force", action="store_true", help="scalability: re-evaluate runs that already have a matching evaluation")
    parser.add_argument("--only", default=None, metavar="GLOB", help="scalability: only the runs whose name matches (as lemurs sweep --only)")
    parser.add_argument("--task-option", "--task_option", dest="task_options", action="append", default=[], metavar="NAME=VALUE", help="change a task option for this evaluation (repeatable), e.g. evaluation_spread=density: flocking starts that keep the 4-robot density at every n")
    parser.add_argument("--threads", type=int, default=None, help=f"torch threads (default: chosen from the team sizes, one for teams under {MANY_ROBOTS} robots; OMP_NUM_THREADS when set)")
    parser.add_argument("--no-progress", "--no_progress", dest="no_progress", action="store_true", help="no progress bar")
    return parser


def parse_task_options(items: Sequence[str]) -> dict[str, Any]:
    """``["evaluation_spread=density", "step=0.02"]`` → ``{"evaluation_spread": "density", "step": 0.02}``
    (values read as YAML scalars)."""
    options: dict[str, Any] = {}
    for item in items:
        name, equals, value = item.partition("=")
        if not equals or not name.strip():
            raise EvaluationError(f"--task-option takes NAME=VALUE, got {item!r}")
        try:
            options[name.strip()] = yaml.safe_load(value) if value.strip() else value
        except yaml.YAMLError as error:
            raise EvaluationError(f"--task-option {item!r}: value is not a scalar ({error})") from error
    return options


def main(argv: Sequence[str] | None = None) -> int:
    """``lemurs evaluate``: 0 done, 1 nothing could be evaluated, 2 bad input (one-line error)."""
    parser = build_parser()
    args, code = parse_or_exit_code(parser, argv)
    if code is not None:
        return code
    prog = parser.prog
    if args.threads is not None and args.threads < 1:
        print(f"{prog}: error: --threads must be at least 1, got {args.threads}", file=sys.stderr)
        return 2
    use_threads(args.threads, args.robots or DEFAULT_ROBOTS, prog=prog)
    try:
        if args.scalability:
            if args.checkpoint:
                raise EvaluationError("pass either a checkpoint or --scalability SWEEP_DIR, not both")
            if args.task_options:
                raise EvaluationError("--task-option applies to one checkpoint, not to --scalability")
            from lemurs.studies.scalability import format_markdown as scalability_markdown
            from lemurs.studies.scalability import SCALABILITY_ROBOTS, scalability

            result = scalability(
                args.scalability,
                robots=args.robots or list(SCALABILITY_ROBOTS),
                trials=args.trials,
                horizon=args.horizon,
                seed=args.seed,
                checkpoint_name=args.checkpoint_name,
                out=args.out,
                collision_distance=args.collision_distance,
                goal_tolerance=args.goal_tolerance,
                goal_reference=args.goal_reference,
                force=args.force,
                progress=not args.no_progress,
                only=args.only,
            )
            print(scalability_markdown(result))
            print(f"\nwrote {result['out']}/ (scalability.json, scalability.csv, scalability.md, scalability.png)")
            return 0 if result["rows"] else 1
        if not args.checkpoint:
            raise EvaluationError("a checkpoint path is required (or --scalability SWEEP_DIR)")
        task_options = parse_task_options(args.task_options)
        report = evaluate(
            args.checkpoint,
            robots=args.robots,
            trials=args.trials,
            horizon=args.horizon,
            seed=args.seed,
            task=args.task,
            out=args.out,
            plots=args.plots,
            gif=args.gif,
            plot_robots=args.plot_robots,
            collision_distance=args.collision_distance,
            goal_tolerance=args.goal_tolerance,
            goal_reference=args.goal_reference,
            progress=not args.no_progress,
            strict=True,
            overwrite=args.overwrite,
            task_options=task_options,
        )
    except (CheckpointError, EvaluationError, UnknownNameError, OSError, ValueError) as error:
        message = " ".join(str(error).split())
        print(f"{prog}: error: {message}", file=sys.stderr)
        return 2
    print(format_markdown(report))
    print(f"wrote {Path(report['out']) / REPORT_JSON} and {REPORT_MARKDOWN}")
    evaluated = any(record["status"] == "evaluated" for record in report["team_sizes"])
    if not evaluated:
        print(f"{prog}: no team size could be evaluated (see 'Missing team sizes')", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
