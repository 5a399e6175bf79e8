"""Closed-loop quality of trained policies against the targets of method §3.1.

Every completed run of a sweep (``lemurs sweep SPEC``; e.g. ``configs/sweeps/closed_loop_cpu.yaml``
for the default recipe, 3 tasks × 3 seeds) is evaluated from its policy (``tuned.ckpt`` where its
recipe ends with the closed-loop tuning stage, else ``best.ckpt``:
:func:`lemurs.checkpoints.run_policy_checkpoint`) with
:func:`lemurs.studies.evaluate.evaluate` — the same seeded starts for the expert and the policy, 10 s
under what the robots execute (``ṗ = v, v̇ = u``) — at each ``--robots`` size. One row per
(variant, task, n), mean over the seeds (``*_per_seed`` lists every seed):

- ``final_learned`` / ``final_expert``: mean final distance to the goals [m]; ``ratio`` their
  quotient; target ``ratio ≤ 3`` (and, on fixed swapping, no worse than the authors'
  release's learned flow: 0.069 / 0.037 / 0.045 m at n = 4 / 12 / 64, ``release_m``);
- ``min_distance_ratio``: the learned rollout's minimum inter-robot distance over the
  expert's; target ≥ 0.5;
- ``h_nonincreasing``: fraction of executed Euler steps along which H does not rise; target
  ≥ 0.99 for the matched head;
- ``dhdt_nonpositive``: fraction of the sampled executed states (every 5th) at which the
  continuous-time ``dH/dt = ∇H · [v, u]`` is ≤ 0, what the matched head guarantees;
- ``diverged``: diverged trials over all trials; target 0;
- ``loss_per_robot``: the test loss per robot (method §4: the squared state error against the
  expert from the same start, averaged over the 10 s) — how closely the robots follow the
  demonstrations, beside where they end up;
- ``loss_n_over_train_n``: test loss per robot at n over that at the smallest team size
  evaluated (n = 4 by default, whatever the run trained on: the target's reference);
  target ≤ 10 at n = 64.

``--checkpoints A B …`` evaluates those checkpoints instead of a sweep's runs (``lemurs
finetune``'s outputs, say), one variant per task and backbone (``--label`` names it), each
checkpoint counting as one seed.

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

#: Final distance of the authors' release's learned flow on fixed swapping (method §6), per n.
RELEASE_FIXED_SWAPPING = {4: 0.069, 12: 0.037, 64: 0.045}
TARGET_RATIO = 3.0
TARGET_MIN_DISTANCE_RATIO = 0.5
TARGET_H_NONINCREASING = 0.99
TARGET_LOSS_GROWTH = 10.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--sweep", help="sweep directory (lemurs sweep ...), e.g. sweeps/closed_loop_cpu")
    source.add_argument("--checkpoints", nargs="+", metavar="CKPT", help="checkpoints to evaluate instead, one seed each")
    parser.add_argument("--label", default="checkpoints", help="variant name of --checkpoints (default 'checkpoints')")
    parser.add_argument("--robots", type=int, nargs="+", default=[4, 12, 64], help="team sizes (default 4 12 64)")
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
    if row["ratio"] is None or row["ratio"] > TARGET_RATIO:
        missed.append(f"ratio>{TARGET_RATIO:g}")
    release = row.get("release_m")
    if release is not None and (row["final_learned"] is None or row["final_learned"] > release):
        missed.append("release")
    if row["min_distance_ratio"] is None or row["min_distance_ratio"] < TARGET_MIN_DISTANCE_RATIO:
        missed.append("min distance")
    if row["structure"] == "matched" and (row["h_nonincreasing"] or 0.0) < TARGET_H_NONINCREASING:
        missed.append("H")
    if row["diverged"]:
        missed.append("diverged")
    growth = row.get("loss_n_over_train_n")
    if row["robots"] == 64 and (growth is None or growth > TARGET_LOSS_GROWTH):
        missed.append("loss growth")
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
        evaluated_n = {int(r) for _, result in seeds for r in result}
        for robots in args.robots:
            per_seed = [result[robots] for _, result in seeds if robots in result]
            if not per_seed:
                continue
            smallest = min(evaluated_n)
            base_loss = _mean([result[smallest]["loss_per_robot"] for _, result in seeds if smallest in result])
            row: dict[str, Any] = {
                "variant": variant,
                "task": task,
                "backbone": backbone,
                "robots": robots,
                "seeds": len(per_seed),
                "structure": per_seed[0]["structure"],
                "final_learned": _mean([r["final_learned"] for r in per_seed]),
                "final_expert": _mean([r["final_expert"] for r in per_seed]),
            }
            row["ratio"] = (
                row["final_learned"] / row["final_expert"] if row["final_learned"] is not None and row["final_expert"] else None
            )
            row["release_m"] = RELEASE_FIXED_SWAPPING.get(robots) if task == "fixed_swapping" else None
            min_learned, min_expert = _mean([r["min_learned"] for r in per_seed]), _mean([r["min_expert"] for r in per_seed])
            row["min_distance_ratio"] = min_learned / min_expert if min_learned is not None and min_expert else None
            row["h_nonincreasing"] = _mean([r["h_nonincreasing"] for r in per_seed])
            row["dhdt_nonpositive"] = _mean([r["dhdt_nonpositive"] for r in per_seed])
            row["diverged"] = sum(r["diverged"] for r in per_seed)
            loss = _mean([r["loss_per_robot"] for r in per_seed])
            row["loss_per_robot"] = loss
            row["loss_n_over_train_n"] = loss / base_loss if loss is not None and base_loss else None
            row["meets"] = _misses(row)
            row["final_learned_per_seed"] = [r["final_learned"] for r in per_seed]
            rows.append(row)
    return rows
