"""``lemurs finetune``: a trained policy tuned on its own 10 s closed loop (method §3.1, §4).

Imitation fits windows of the demonstrations, so a policy that follows the expert well ends
where the expert ends: on fixed swapping at n = 64 the expert is still 0.33 m from the goals
after 10 s (both reach them by 20 s). This stage rolls the policy out under what the robots
execute (``ṗ = v, v̇ = u``, Euler, the task's ``K`` steps) from fresh training starts at each
``--robots`` size and backpropagates through the whole rollout the
:func:`~lemurs.training.closed_loop.closed_loop_objective`: the squared distance to the goals
over the last ``--tail`` seconds, plus a hinge on pairs closer than ``--safe-distance``.
Plain torch (Adam, gradient norm clipped to 1); no demonstrations are read. The defaults
(teams of 4, 12 and 64, 8 starts each, 120 steps of lr 0.002) are the measured best
(docs/results.md). On a fixed graph the rollouts run compiled by default (``--no-compile``:
eager), checked against eager on the first one: 3× faster per step than eager, after a cold compile
of about 3 min paid once (docs/benchmarks.md). On a time-varying graph they run eager unless ``--compile``
is given: every neighbourhood width the rollouts meet is a compiled graph of its own, and
new starts keep meeting new widths (measured slower than eager over the first steps).

It trades imitation for arrival: the tuned policy leaves the expert's trajectories (its test
loss per robot rises) to reach the goals sooner. Measured in docs/results.md ("Tuned on the
closed loop"). The checkpoint given is only read; the tuned policy is written to ``--out``
(refused if it exists, unless ``--overwrite``; never the input), with the options, the
objective per step and the input's own metadata (``trained``: its run, seed, data). A
non-finite objective stops the run before anything is written.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import torch

from lemurs.checkpoints import CheckpointError, checkpoint_metadata, load_policy, save_policy
from lemurs.compiled import execution_path
from lemurs.head import PortHamiltonianPolicy
from lemurs.training.closed_loop import DEFAULT_SAFE_DISTANCE, closed_loop_objective, energy_rises
from lemurs.threads import MANY_ROBOTS, use_threads
from lemurs.verb_parser import VerbParser, parse_or_exit_code

#: Largest gradient norm of one step (the rollout is 250 Euler steps deep).
GRADIENT_CLIP = 1.0


class FinetuneError(ValueError):
    """Bad input to the closed-loop tuning, or an objective that left the finite numbers."""


def compiles_rollouts(policy: PortHamiltonianPolicy, choice: bool | None) -> bool:
    """Whether the tuning rolls ``policy`` out compiled: ``choice``, or by default on a fixed graph
    only (a time-varying graph meets one compiled graph per neighbourhood width: measured slower)."""
    return (not policy.task.time_varying) if choice is None else bool(choice)


def check_finetune_options(
    policy: PortHamiltonianPolicy,
    *,
    steps: int,
    lr: float,
    robots: Sequence[int],
    trials: int,
    tail: float,
    safe_distance: float,
    collision_weight: float,
    energy_weight: float,
    **_: Any,
) -> None:
    """Raise :class:`FinetuneError` naming the first option :func:`finetune` cannot run with."""
    for name, value in (("steps", steps), ("trials", trials)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise FinetuneError(f"{name} must be a positive integer, got {value!r}")
    for name, value in (("lr", lr), ("tail", tail), ("safe_distance", safe_distance)):
        if not value > 0:
            raise FinetuneError(f"{name} must be positive, got {value!r}")
    for name, value in (("collision_weight", collision_weight), ("energy_weight", energy_weight)):
        if not value >= 0:
            raise FinetuneError(f"{name} must be non-negative, got {value!r}")
    if not robots:
        raise FinetuneError("robots must name at least one team size")
    for size in robots:
        if not policy.any_team_size and size != policy.task.num_robots:
            raise FinetuneError(
                f"robots {size}: backbone {policy.backbone_name!r} is a fixed-size encoder built for teams of "
                f"{policy.task.num_robots} robots; pass {policy.task.num_robots}"
            )
        try:
            policy.task_for(size)
        except ValueError as error:
            raise FinetuneError(f"robots {size}: task {policy.task.name!r} rejects it: {' '.join(str(error).split())}") from None


def finetune(
    policy: PortHamiltonianPolicy,
    *,
    steps: int = 120,
    lr: float = 2e-3,
    robots: Sequence[int] = (4, 12, 64),
    trials: int = 8,
    tail: float = 1.0,
    safe_distance: float = DEFAULT_SAFE_DISTANCE,
    collision_weight: float = 10.0,
    energy_weight: float = 0.0,
    seed: int = 0,
    progress: bool = False,
) -> list[dict[str, float]]:
    """Tune ``policy`` in place on its closed loop; returns the objective of every step.

    Each step draws ``trials`` training starts (``task.sample_initial``) per team size in
    ``robots``, rolls them out for the task's ``K`` steps with gradients, and takes one Adam
    step on the sum over sizes of :func:`closed_loop_objective` (plus ``energy_weight`` times
    :func:`energy_rises`, the rises of ``H_θ`` along the executed samples, where it is positive).
    """
    check_finetune_options(
        policy, steps=steps, lr=lr, robots=robots, trials=trials, tail=tail, safe_distance=safe_distance,
        collision_weight=collision_weight, energy_weight=energy_weight,
    )  # fmt: skip
    generator = torch.Generator().manual_seed(int(seed))
    optimizer = torch.optim.Adam(policy.parameters(), lr=lr)
    history: list[dict[str, float]] = []
    policy.train()
    for step in range(steps):
        begin = time.perf_counter()
        optimizer.zero_grad()
        parts: dict[str, float] = {}
        total = 0.0
        for size in robots:
            task = policy.task_for(size)
            state, goal = task.sample_initial(trials, generator)
            trajectory = policy.rollout(state, goal, int(task.samples), dynamics="robots")
            tail_samples = max(1, round(tail / task.step))
            objective, reach, collide = closed_loop_objective(
                trajectory, goal, tail_samples, safe_distance, collision_weight
            )
            if energy_weight > 0:
                rises = energy_rises(policy, trajectory, goal)
                objective = objective + energy_weight * rises
                parts[f"energy_rises_n{size}"] = float(rises.detach())
            if not torch.isfinite(objective):
                raise FinetuneError(
                    f"the closed-loop objective at n = {size} is {float(objective.detach())} at step {step}: nothing was "
                    "written; try a smaller learning rate (--lr, or tuning.lr in a fit config)"
                )
            objective.backward()
            total += float(objective.detach())
            parts[f"reach_n{size}"], parts[f"collision_n{size}"] = float(reach.detach()), float(collide.detach())
        torch.nn.utils.clip_grad_norm_(policy.parameters(), GRADIENT_CLIP)
        optimizer.step()
        record = {"step": step, "objective": total, **parts, "seconds": time.perf_counter() - begin}
        history.append(record)
        if progress:
            print(f"step {step + 1}/{steps}: objective {record['objective']:.5f} ({record['seconds']:.1f} s)", flush=True)
    policy.eval()
    return history


def build_parser() -> VerbParser:
    """The parser of ``lemurs finetune``."""
    parser = VerbParser(
        prog="lemurs finetune",
        description="Tune a trained policy on its own 10 s closed loop (ṗ = v, v̇ = u): backpropagate the "
        "distance to the goals over the last --tail seconds, plus a hinge on pairs closer than "
        "--safe-distance, through whole rollouts from fresh starts. The checkpoint is only read; the tuned "
        "policy goes to --out.",
    )
    parser.add_argument("checkpoint", help="checkpoint to start from (lemurs fit's best.ckpt, or save_policy's)")
    parser.add_argument("--out", required=True, help="where the tuned policy is written (refused if it exists, unless --overwrite)")
    parser.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    parser.add_argument("--steps", type=int, default=120, help="optimizer steps (default 120)")
    parser.add_argument("--lr", type=float, default=2e-3, help="Adam learning rate (default 0.002)")
    parser.add_argument("--robots", type=int, nargs="+", default=[4, 12, 64], metavar="N", help="team sizes rolled out at every step (default 4 12 64)")
    parser.add_argument("--trials", type=int, default=8, help="fresh starts per team size and step (default 8)")
    parser.add_argument("--tail", type=float, default=1.0, metavar="SECONDS", help="the last seconds of the rollout whose distance to the goals counts (default 1)")
    parser.add_argument("--safe-distance", "--safe_distance", dest="safe_distance", type=float, default=DEFAULT_SAFE_DISTANCE, metavar="M", help=f"pairs closer than this are penalised (default {DEFAULT_SAFE_DISTANCE} m)")
    parser.add_argument("--collision-weight", "--collision_weight", dest="collision_weight", type=float, default=10.0, help="weight of the pair hinge (default 10)")
    parser.add_argument("--energy-weight", "--energy_weight", dest="energy_weight", type=float, default=0.0, help="weight of the rises of H along the executed samples (default 0: off)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the starts (default 0)")
    parser.add_argument(
        "--compile", action=argparse.BooleanOptionalAction, default=None,
        help="roll out with the compiled head, checked against eager on the first rollout (default: on for tasks "
        "with a fixed graph, measured 3x faster per step after a cold compile of about 3 min, cached; off "
        "for time-varying graphs, which meet one compiled graph per neighbourhood width: measured slower)",
    )  # fmt: skip
    parser.add_argument("--threads", type=int, default=None, help=f"torch threads (default: chosen from the team sizes, one for teams under {MANY_ROBOTS} robots; OMP_NUM_THREADS when set)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``lemurs finetune``: 0 done, 2 bad input or a non-finite objective (one-line error)."""
    parser = build_parser()
    args, code = parse_or_exit_code(parser, argv)
    if code is not None:
        return code
    prog = parser.prog
    try:
        source, out = Path(args.checkpoint), Path(args.out)
        if out.exists() and out.resolve() == source.resolve():
            raise FinetuneError("--out is the checkpoint being tuned; choose another path (the input is only read)")
        if out.exists() and not args.overwrite:
            raise FinetuneError(f"--out {str(out)!r} exists; pass --overwrite to replace it")
        if args.threads is not None and args.threads < 1:
            raise FinetuneError(f"--threads must be at least 1, got {args.threads}")
        use_threads(args.threads, args.robots, prog="lemurs finetune")
        policy = load_policy(source)
        if compiles_rollouts(policy, args.compile):
            policy = load_policy(source, compile=True)
        options: dict[str, Any] = {
            "steps": args.steps, "lr": args.lr, "robots": list(args.robots), "trials": args.trials, "tail": args.tail,
            "safe_distance": args.safe_distance, "collision_weight": args.collision_weight,
            "energy_weight": args.energy_weight, "seed": args.seed,
        }  # fmt: skip
        history = finetune(policy, progress=True, **options)
    except (CheckpointError, FinetuneError, OSError) as error:
        print(f"{prog}: error: {' '.join(str(error).split())}", file=sys.stderr)
        return 2
    trained = {key: value for key, value in checkpoint_metadata(source).items() if key != "policy_config"}
    save_policy(
        policy, out, finetuned_from=str(source), trained=trained, finetune=options, finetune_history=history,
        rollouts=execution_path(policy),
    )  # fmt: skip
    summary = {"out": str(out), "objective_first": history[0]["objective"], "objective_last": history[-1]["objective"]}
    print(json.dumps({**summary, "rollouts": execution_path(policy)}))
    return 0


__all__ = ["FinetuneError", "check_finetune_options", "compiles_rollouts", "finetune", "main", "build_parser"]

if __name__ == "__main__":
    raise SystemExit(main())
