"""Closed-loop quality of trained policies: how closely the robots follow the expert (method §4).

Every completed run of a sweep (``lemurs sweep SPEC``, e.g. ``configs/sweeps/closed_loop_cpu.yaml``) is
evaluated from its policy (``tuned.ckpt`` where its recipe ends with the closed-loop tuning
stage, else ``best.ckpt``: :func:`lemurs.checkpoints.run_policy_checkpoint`) with
:func:`lemurs.studies.evaluate.evaluate` — the same seeded starts for the expert, the task's
no-interaction reference and the policy, 10 s under what the robots execute (``ṗ = v, v̇ = u``) —
at each ``--robots`` size. One row per (variant, task, n), mean over the seeds (``*_per_seed``
lists every seed), led by the measure that decides the recipes:

- ``interaction_ratio``: the tracking error (mean distance of the robots to the expert's over
  the 10 s) over the no-interaction reference's (the expert without its interaction terms):
  1 follows the expert no better than robots that ignore each other, 0 is perfect imitation.
  Target ≤ 0.5 at n ≤ 64 and ≤ 0.7 at larger n on the swapping tasks, ≤ 0.15 on flocking
  (``ratio``); ``tracking_error`` / ``reference_tracking_error`` its two terms [m];
- ``close_pairs`` / ``expert_close_pairs``: distinct pairs ever within 0.1 m; target: no more
  than the expert's (``pairs``);
- ``final_learned`` / ``final_expert``: mean final distance to the goals [m];
- ``h_nonincreasing``: fraction of executed Euler steps along which H does not rise, and
  ``dhdt_nonpositive``: fraction of the sampled executed states at which the continuous-time
  ``dH/dt = ∇H · [v, u]`` is ≤ 0 (what the matched head guarantees without the pair port,
  method §3.4); target: ``dhdt_nonpositive`` ≥ 0.99 for the matched head (``H``);
- ``diverged``: diverged trials over all trials; target 0;
- ``loss_per_robot``: the test loss per robot (the squared state error against the expert
  from the same start, averaged over the 10 s).

``--checkpoints A B …`` evaluates those checkpoints instead of a sweep's runs, one variant per
task and backbone (``--label`` names it), each checkpoint counting as one seed.

``--imitation-too`` adds, for every tuned run, its ``best.ckpt`` (the policy before the
tuning stage) as the variant ``… (imitation)``.

``--untrained-too`` adds, for every run, the same policy before training (its config, weights
drawn with the run's seed) as the variant ``… (untrained)``: what the head's structure and
initial gains do alone, so that a row shows what training added.

``meets`` lists the targets a row misses (``-`` when it meets them all). No timing: the
``--repeats`` option is unused.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path
from typing import Any

#: Targets of the interaction ratio: at most this up to ``LARGE_TEAM`` robots, and beyond it.
TARGET_INTERACTION = {"fixed_swapping": (0.5, 0.7), "time_varying_swapping": (0.5, 0.7), "flocking": (0.15, 0.15)}
LARGE_TEAM = 64
TARGET_DHDT_NONPOSITIVE = 0.99


def add_arguments(parser: argparse.ArgumentParser) -> None:
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--sweep", help="sweep directory (lemurs sweep ...), e.g. sweeps/closed_loop_cpu")
    source.add_argument("--checkpoints", nargs="+", metavar="CKPT", help="checkpoints to evaluate instead, one seed each")
    parser.add_argument("--label", default="checkpoints", help="variant name of --checkpoints (default 'checkpoints')")
    parser.add_argument("--robots", type=int, nargs="+", default=[4, 12, 32, 64, 128], help="team sizes (default 4 12 32 64 128)")
    parser.add_argument("--trials", type=int, default=10, help="trials per team size (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the evaluation starts (default 0)")
    parser.add_argument(
        "--imitation-too", action="store_true", help="also evaluate each tuned run's best.ckpt, its policy before the tuning stage"
    )
    parser.add_argument(
        "--untrained-too", action="store_true", help="also evaluate each run's policy before training (its config, seeded)"
    )


def _variant(entry: dict[str, Any]) -> str:
    """The run's options besides task, backbone and seed, as ``key=value`` text."""
    overrides = entry.get("axes") or entry.get("overrides") or {}
    return ", ".join(f"{key}={value}" for key, value in sorted(overrides.items())) or "default"


def untrained_policy(checkpoint: Path, seed: int) -> Any:
    """The checkpoint's policy as it was before training: its config, weights drawn after
    ``torch.manual_seed(seed)``."""
    import torch

    from lemurs.checkpoints import load_policy
    from lemurs.head import create_policy

    config = load_policy(checkpoint).config
    torch.manual_seed(seed)
    return create_policy(**config)


def evaluate_run(checkpoint: Any, robots: list[int], trials: int, seed: int) -> dict[int, dict[str, Any]]:
    """The trial means of one checkpoint's (or policy's) evaluation, per team size."""
    from lemurs.studies.evaluate import evaluate

    report = evaluate(checkpoint, robots=robots, trials=trials, seed=seed, progress=False, write=False)
    structure = report["policy_config"].get("structure", "paper")
    result: dict[int, dict[str, Any]] = {}
    for record in report["team_sizes"]:
        if record["status"] != "evaluated":
            continue
        metric = {name: values.get("mean") for name, values in record["metrics"].items()}
        diverged = record["metrics"]["diverged"]
        result[int(record["robots"])] = {
            "structure": structure,
            "interaction_ratio": metric["interaction_ratio"],
            "tracking_error": metric["tracking_error"],
            "reference_tracking_error": metric["reference_tracking_error"],
            "close_pairs": metric["close_pairs"],
            "expert_close_pairs": metric["expert_close_pairs"],
            "final_learned": metric["final_distance_learned"],
            "final_expert": metric["final_distance_expert"],
            "min_learned": metric["min_distance_learned"],
            "min_expert": metric["min_distance_expert"],
            "h_nonincreasing": metric["energy_nonincreasing"],
            "dhdt_nonpositive": metric.get("energy_rate_nonpositive"),
            "loss_per_robot": metric["loss_per_robot"],
            "diverged": round((diverged["mean"] or 0.0) * diverged["total"]),
            "trials": diverged["total"],
        }
    return result


def _mean(values: list[float | None]) -> float | None:
    finite = [v for v in values if v is not None]
    return statistics.fmean(finite) if finite else None


def _misses(row: dict[str, Any]) -> str:
    missed = []
    small, large = TARGET_INTERACTION.get(row["task"], (0.5, 0.7))
    target = small if row["robots"] <= LARGE_TEAM else large
    if row["interaction_ratio"] is None or row["interaction_ratio"] > target:
        missed.append(f"ratio>{target:g}")
    if row["close_pairs"] is None or row["expert_close_pairs"] is None or row["close_pairs"] > row["expert_close_pairs"]:
        missed.append("pairs")
    if row["structure"] == "matched" and (row["dhdt_nonpositive"] or 0.0) < TARGET_DHDT_NONPOSITIVE:
        missed.append("H")
    if row["diverged"]:
        missed.append("diverged")
    return ", ".join(missed) or "-"


def evaluated_checkpoints(args: argparse.Namespace) -> list[tuple[Path, str, str, str, int]]:
    """(checkpoint, variant, task, backbone, seed) of every policy to evaluate: the completed
    runs of ``--sweep`` (their policy: ``tuned.ckpt``, else ``best.ckpt``; with ``--imitation-too``
    a tuned run's ``best.ckpt`` too, as the variant ``… (imitation)``) or the ``--checkpoints`` given."""
    if getattr(args, "checkpoints", None):
        from lemurs.checkpoints import CheckpointError, load_policy

        found = []
        for seed, name in enumerate(args.checkpoints):
            try:
                policy = load_policy(name)
            except (CheckpointError, OSError) as error:
                raise SystemExit(f"lemurs bench closed-loop: {' '.join(str(error).split())}") from None
            found.append((Path(name), args.label, policy.task.name, policy.backbone_name, seed))
        return found
    from lemurs.studies.sweep.index import load_index

    sweep = Path(args.sweep)
    index = load_index(sweep)
    completed = [entry for entry in index["runs"] if entry.get("status") == "completed"]
    if not completed:
        raise SystemExit(f"lemurs bench closed-loop: no completed runs in {str(sweep)!r}; run 'lemurs sweep' first")
    from lemurs.checkpoints import BEST_CHECKPOINT, TUNED_CHECKPOINT, run_policy_checkpoint

    found = []
    for entry in completed:
        run_dir = Path(entry["run_dir"])
        run_dir = run_dir if run_dir.is_absolute() else sweep / run_dir
        policy = run_policy_checkpoint(run_dir / "checkpoints")
        variant, task, backbone, seed = _variant(entry), entry["task"], entry["backbone"], int(entry.get("seed", 0))
        found.append((policy, variant, task, backbone, seed))
        if getattr(args, "imitation_too", False) and policy.name == TUNED_CHECKPOINT:
            found.append((policy.with_name(BEST_CHECKPOINT), f"{variant} (imitation)", task, backbone, seed))
    return found


def run(args: argparse.Namespace) -> list[dict[str, Any]]:
    groups: dict[tuple[str, str, str], list[tuple[int, dict[int, dict[str, Any]]]]] = {}
    for checkpoint, variant, task, backbone, seed in evaluated_checkpoints(args):
        result = evaluate_run(checkpoint, list(args.robots), args.trials, args.seed)
        groups.setdefault((variant, task, backbone), []).append((seed, result))
        if getattr(args, "untrained_too", False):
            untrained = untrained_policy(checkpoint, seed)
            result = evaluate_run(untrained, list(args.robots), args.trials, args.seed)
            groups.setdefault((f"{variant} (untrained)", task, backbone), []).append((seed, result))
    rows = []
    for (variant, task, backbone), seeds in groups.items():
        for robots in args.robots:
            per_seed = [result[robots] for _, result in seeds if robots in result]
            if not per_seed:
                continue
            row: dict[str, Any] = {
                "variant": variant,
                "task": task,
                "backbone": backbone,
                "robots": robots,
                "seeds": len(per_seed),
                "structure": per_seed[0]["structure"],
            }
            for name in (
                "interaction_ratio", "tracking_error", "reference_tracking_error", "close_pairs", "expert_close_pairs",
                "final_learned", "final_expert", "h_nonincreasing", "dhdt_nonpositive", "loss_per_robot",
            ):  # fmt: skip
                row[name] = _mean([r[name] for r in per_seed])
            row["diverged"] = sum(r["diverged"] for r in per_seed)
            row["meets"] = _misses(row)
            row["interaction_ratio_per_seed"] = [r["interaction_ratio"] for r in per_seed]
            row["final_learned_per_seed"] = [r["final_learned"] for r in per_seed]
            rows.append(row)
    return rows
