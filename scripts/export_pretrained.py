"""Write the pretrained examples from sweeps: for every task, the completed run (of all the
sweeps given) whose best checkpoint has the lowest closed-loop validation score
(``best_score`` in its summary: the score its ``best_by`` chose the checkpoint by, the
closed-loop tracking loss ``val_tracking_loss`` in the shipped configs) is saved, weights and policy config only, as
``DEST/{task}-{backbone}.ckpt`` with :func:`lemurs.checkpoints.save_policy` — among the runs that
also track the expert over the first 0.4 s better than standing still at n = 4 and 12 (what
``tests/test_pretrained.py`` asks of an example).

    python scripts/export_pretrained.py examples/pretrained sweeps/closed_loop_cpu [more sweeps ...]
    python scripts/export_pretrained.py --runs 'fixed_swapping-*' examples/pretrained sweeps/closed_loop_cpu

``--runs GLOB`` keeps only the runs whose name matches (a sweep whose variants were chosen by
different scores, say). ``--tuned CKPT`` writes a ``lemurs finetune`` output as
``DEST/{task}-{backbone}-tuned.ckpt`` instead, with its tuning options and history and the
metadata of the checkpoint it was tuned from (``trained``):

    python scripts/export_pretrained.py --tuned outputs/finetune/fixed-s0.ckpt examples/pretrained
"""

from __future__ import annotations

import argparse
import fnmatch
import json
from pathlib import Path

import torch

from lemurs.checkpoints import checkpoint_metadata, load_policy, read_checkpoint, save_policy


def tracks_expert(policy, sizes: tuple[int, ...] = (4, 12), steps: int = 10) -> bool:
    """Whether the policy's first ``steps`` steps from evaluation starts (seed 0, 2 trials) are
    closer to the expert's than standing still would be, at every size."""
    for robots in sizes:
        task = policy.task_for(robots)
        state, goal = task.sample_evaluation_initial(2, torch.Generator().manual_seed(0))
        with torch.no_grad():
            learned = policy.rollout(state, goal, steps=steps)
        expert = task.simulate_expert(state, goal, steps=steps)
        if (learned - expert).pow(2).sum((-1, -2)).mean() >= (state.unsqueeze(0) - expert).pow(2).sum((-1, -2)).mean():
            return False
    return True


def export(sweep_dirs: list[Path], destination: Path, runs: str = "*") -> list[Path]:
    candidates: dict[tuple[str, str], list[tuple[float, Path, dict]]] = {}
    summaries = sorted(path for sweep_dir in sweep_dirs for path in (sweep_dir / "runs").glob("*/summary.json"))
    for summary_path in summaries:
        if not fnmatch.fnmatchcase(summary_path.parent.name, runs):
            continue
        summary = json.loads(summary_path.read_text())
        score = summary.get("best_score")
        if summary.get("status") != "completed" or score is None:
            continue
        candidates.setdefault((summary["task"], summary["backbone"]), []).append((score, summary_path.parent, summary))
    best: dict[tuple[str, str], tuple[float, Path, dict]] = {}
    for key, runs in candidates.items():
        for score, run_dir, summary in sorted(runs, key=lambda run: run[0]):
            if tracks_expert(load_policy(run_dir / "checkpoints" / "best.ckpt")):
                best[key] = (score, run_dir, summary)
                break
            print(f"skipped {run_dir.name}: does not track the expert over the first 0.4 s")
    written = []
    for (task, backbone), (score, run_dir, summary) in sorted(best.items()):
        checkpoint = run_dir / "checkpoints" / "best.ckpt"
        run_metadata = read_checkpoint(checkpoint).get("lemurs_run", {}) or {}
        path = save_policy(
            load_policy(checkpoint),
            destination / f"{task}-{backbone}.ckpt",
            run=run_dir.name,
            seed=summary.get("seed"),
            best_by=summary.get("best_by"),
            best_score=score,
            best_val_loss=summary.get("best_val_loss"),
            steps=summary.get("steps"),
            data=dict(run_metadata.get("data", {}) or {}),
        )
        written.append(path)
    return written


def export_tuned(tuned: Path, destination: Path) -> Path:
    """``DEST/{task}-{backbone}-tuned.ckpt`` from a ``lemurs finetune`` output."""
    metadata = {key: value for key, value in checkpoint_metadata(tuned).items() if key != "policy_config"}
    if "finetune" not in metadata:
        raise SystemExit(f"{tuned}: not a 'lemurs finetune' output (no 'finetune' options in its metadata)")
    if "trained" not in metadata and metadata.get("finetuned_from"):
        source = checkpoint_metadata(metadata["finetuned_from"])
        metadata["trained"] = {key: value for key, value in source.items() if key != "policy_config"}
    policy = load_policy(tuned)
    # no tracking check: a tuned policy leaves the expert's pace by design (it starts faster)
    for robots in (4, 12):
        task = policy.task_for(robots)
        state, goal = task.sample_evaluation_initial(2, torch.Generator().manual_seed(0))
        with torch.no_grad():
            if not torch.isfinite(policy.rollout(state, goal, steps=task.samples)).all():
                raise SystemExit(f"{tuned}: its 10 s rollout at n = {robots} leaves the finite numbers; not exported")
    return save_policy(policy, destination / f"{policy.task.name}-{policy.backbone_name}-tuned.ckpt", **metadata)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("destination", type=Path)
    parser.add_argument("sweeps", type=Path, nargs="*")
    parser.add_argument("--runs", default="*", help="only the runs whose name matches this glob")
    parser.add_argument("--tuned", type=Path, action="append", default=[], help="a 'lemurs finetune' output to export")
    arguments = parser.parse_args()
    if not arguments.sweeps and not arguments.tuned:
        parser.error("give sweep folders, --tuned checkpoints, or both")
    written = export(arguments.sweeps, arguments.destination, arguments.runs) if arguments.sweeps else []
    written += [export_tuned(path, arguments.destination) for path in arguments.tuned]
    for path in written:
        print(f"wrote {path}")
