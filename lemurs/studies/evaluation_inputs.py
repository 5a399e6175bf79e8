"""What ``lemurs evaluate`` accepts, checked before any rollout.

* :func:`resolve_checkpoint` — a checkpoint file, or a run directory (its policy:
  ``checkpoints/tuned.ckpt`` if its recipe tuned it on the closed loop, else
  ``checkpoints/best.ckpt``), or a run's ``checkpoints/`` folder.
* :func:`check_team_sizes` — every requested team size must be one the policy can run: a
  fixed-size backbone only its training size, a task only the sizes it accepts.
* :func:`unsupported_reason` — why a policy cannot run a team size (or ``None``): the same
  rule as :func:`check_team_sizes`, for team sizes that are reported rather than refused.
* :func:`claim_output_folder` / :func:`check_output_folder` — a new evaluation never replaces
  an earlier one: the default folder is numbered (``evaluation``, ``evaluation-2``, …) as runs
  are, and an ``--out`` folder that already holds an evaluation is refused unless overwriting
  is asked for.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

from lemurs.checkpoints import BEST_CHECKPOINT, run_policy_checkpoint

CHECKPOINT_DIR = "checkpoints"


class EvaluationError(ValueError):
    """Options that cannot be evaluated (task mismatch, team size, bad trials or horizon, output folder)."""


def resolve_checkpoint(path: str | os.PathLike) -> Path:
    """The checkpoint file ``path`` names: itself, or a run directory's policy
    (:func:`~lemurs.checkpoints.run_policy_checkpoint`: ``tuned.ckpt``, else ``best.ckpt``)."""
    path = Path(path).expanduser()
    if not path.is_dir():
        return path
    for candidate in (run_policy_checkpoint(path / CHECKPOINT_DIR), run_policy_checkpoint(path)):
        if candidate.is_file():
            return candidate
    found = sorted(p.relative_to(path).as_posix() for p in path.rglob("*.ckpt"))[:5]
    hint = f"; checkpoints in it: {', '.join(found)}" if found else "; it holds no .ckpt file"
    raise EvaluationError(
        f"{str(path)!r} is a folder without {CHECKPOINT_DIR}/{BEST_CHECKPOINT}: give a run directory "
        f"or a checkpoint file{hint}"
    )


def default_team_sizes(policy: Any, requested: Sequence[int] | None, default: Sequence[int]) -> list[int]:
    """``requested``, or ``default`` — for a fixed-size backbone its own training size."""
    if requested is not None:
        return list(requested)
    return list(default) if policy.any_team_size else [int(policy.task.num_robots)]


def check_team_sizes(policy: Any, sizes: Sequence[int], option: str = "--robots") -> None:
    """Raise :class:`EvaluationError` naming the first size the policy cannot run."""
    trained = int(policy.task.num_robots)
    for size in sizes:
        if not policy.any_team_size and size != trained:
            raise EvaluationError(
                f"{option} {size}: backbone {policy.backbone_name!r} is a fixed-size encoder built for teams of "
                f"{trained} robots; pass {option} {trained}"
            )
        try:
            policy.task_for(size)
        except ValueError as error:
            message = " ".join(str(error).split())
            raise EvaluationError(f"{option} {size}: task {policy.task.name!r} rejects it: {message}") from None


def unsupported_reason(policy: Any, robots: int) -> str | None:
    """Why ``policy`` cannot be evaluated with ``robots`` robots, or ``None`` when it can."""
    trained = policy.task.num_robots
    if not policy.any_team_size and robots != trained:
        return (
            f"backbone {policy.backbone_name!r} has weights sized for teams of {trained} robots "
            f"(a fixed-size encoder, paper Sec. Results), so it is evaluated at n = {trained} only"
        )
    try:
        policy.task_for(robots)
    except ValueError as error:
        return f"task {policy.task.name!r} rejects {robots} robots: {error}"
    return None


def check_output_folder(folder: Path, marker: str, overwrite: bool) -> None:
    """An explicit ``--out`` must not hold an earlier evaluation (its ``marker`` file) unless ``overwrite``."""
    if folder.exists() and not folder.is_dir():
        raise EvaluationError(f"output folder {str(folder)!r} exists and is not a folder; pass another --out")
    if not overwrite and (folder / marker).exists():
        raise EvaluationError(
            f"--out {str(folder)!r} already holds an evaluation ({marker}); pass another --out, leave --out "
            f"out for a new numbered folder beside the checkpoint, or add --overwrite to replace it"
        )


def free_output_folder(folder: Path) -> Path:
    """``folder`` if it does not exist, else the first free ``folder-2``, ``folder-3``, …"""
    candidate, suffix = folder, 1
    while candidate.exists():
        suffix += 1
        candidate = folder.with_name(f"{folder.name}-{suffix}")
    return candidate


def claim_output_folder(folder: Path) -> Path:
    """Create and return the first free of ``folder``, ``folder-2``, … (``mkdir`` is atomic)."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    candidate = free_output_folder(folder)
    while True:
        try:
            candidate.mkdir()
            return candidate
        except FileExistsError:
            candidate = free_output_folder(folder)
