"""The closed-loop tuning stage of ``lemurs fit`` (``tuning.steps > 0``), method §3.1, §4.

A recipe can end with :func:`lemurs.training.finetune.finetune` run on the run's own
``checkpoints/best.ckpt`` once imitation has finished: the policy is rolled out for the whole
10 s under what the robots execute (``ṗ = v, v̇ = u``) from fresh training starts and tuned on
where the robots end (``lemurs finetune`` as a second command does the same to any
checkpoint). The stage writes ``checkpoints/tuned.ckpt`` (``best.ckpt`` is kept: the imitation
policy), logs its objective per step to the run's loggers after the training steps
(``tune_objective``, ``tune_reach_n{N}``, ``tune_collision_n{N}``; wandb and metrics.csv), and
scores both policies on the closed-loop validation starts that chose ``best.ckpt``
(``model.closed_loop_robots``), recorded in ``summary.json`` under ``tuning``. A run whose
tuning fails (a non-finite objective) or is interrupted keeps everything the imitation wrote
and ends ``failed`` with the reason; resuming it (``--ckpt_path last``) runs the stage again
without training further. Options a policy cannot be tuned with (a team size its task or a
fixed-size backbone rejects) are refused before any work.

``lemurs evaluate RUN_DIR`` and ``lemurs bench closed-loop --sweep`` read a tuned run's
``tuned.ckpt`` (:func:`lemurs.checkpoints.run_policy_checkpoint`).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence

from lemurs.checkpoints import TUNED_CHECKPOINT, checkpoint_metadata, load_policy, save_policy
from lemurs.compiled import execution_path
from lemurs.head import PortHamiltonianPolicy
from lemurs.numbers import finite_or_none
from lemurs.training.closed_loop import DEFAULT_SAFE_DISTANCE, closed_loop_scores
from lemurs.training.finetune import FinetuneError, check_finetune_options, compiles_rollouts, finetune

__all__ = ["ClosedLoopTuning", "check_tuning", "tune_run"]

@dataclass
class ClosedLoopTuning:
    """``tuning:`` of a fit config: :func:`~lemurs.training.finetune.finetune` after imitation.

    Args:
        steps: Adam steps of the tuning; ``0`` (the default) leaves it out.
        robots: team sizes rolled out at every step.
        trials: fresh training starts per team size and step.
        lr: Adam learning rate.
        tail: the last seconds of the rollout whose distance to the goals counts.
        safe_distance: pairs closer than this [m] are penalised by the hinge.
        collision_weight: weight of the pair hinge.
        energy_weight: weight of the rises of H along the executed samples (0: off).
        seed: seed of the starts.
        compile: roll out with the compiled head (``None``: on a fixed graph only, as
            ``lemurs finetune``).
    """

    steps: int = 0
    robots: list[int] = field(default_factory=lambda: [4, 12, 64])
    trials: int = 8
    lr: float = 2e-3
    tail: float = 1.0
    safe_distance: float = DEFAULT_SAFE_DISTANCE
    collision_weight: float = 10.0
    energy_weight: float = 0.0
    seed: int = 0
    compile: Optional[bool] = None

    def finetune_options(self) -> dict[str, Any]:
        """The keyword arguments of :func:`~lemurs.training.finetune.finetune`."""
        options = asdict(self)
        options.pop("compile")
        options["robots"] = [int(size) for size in self.robots]
        return options


def check_tuning(tuning: ClosedLoopTuning, policy: PortHamiltonianPolicy) -> None:
    """Raise :class:`~lemurs.training.finetune.FinetuneError` for options ``policy`` cannot be tuned with."""
    if isinstance(tuning.steps, bool) or not isinstance(tuning.steps, int) or tuning.steps < 0:
        raise FinetuneError(f"tuning.steps must be 0 (off) or a positive integer, got {tuning.steps!r}")
    if tuning.steps:
        check_finetune_options(policy, **tuning.finetune_options())


def tune_run(
    best_checkpoint: Path,
    tuning: ClosedLoopTuning,
    *,
    closed_loop_robots: Sequence[int],
    closed_loop_trials: int,
    closed_loop_seed: int,
    loggers: Sequence[Any] = (),
    first_step: int = 0,
    progress: bool = False,
) -> dict[str, Any]:
    """Tune the policy of ``best_checkpoint``, write ``tuned.ckpt`` beside it; returns the
    ``tuning`` record of ``summary.json``.

    Each step's objective goes to every logger at step ``first_step + k`` (``k`` from 0: the
    step after the last training step's row). Both policies are
    scored by :func:`~lemurs.training.closed_loop.closed_loop_scores` at ``closed_loop_robots``
    (the mean over sizes of the interaction ratio, the final distance and the tracking loss,
    as ``val_interaction_ratio``, ``val_final_distance`` and ``val_tracking_loss`` are). Nothing is written if the tuning fails.
    """
    begin = time.perf_counter()
    imitation = load_policy(best_checkpoint)
    policy = load_policy(best_checkpoint, compile=compiles_rollouts(imitation, tuning.compile))
    options = tuning.finetune_options()
    history = finetune(policy, progress=progress, **options)
    for record in history:
        metrics = {f"tune_{key}": value for key, value in record.items() if key not in ("step", "seconds")}
        for logger in loggers:
            logger.log_metrics(metrics, step=first_step + int(record["step"]))
    for logger in loggers:
        logger.finalize("success")
    out = best_checkpoint.with_name(TUNED_CHECKPOINT)
    trained = {key: value for key, value in checkpoint_metadata(best_checkpoint).items() if key != "policy_config"}
    save_policy(
        policy, out, finetuned_from=str(best_checkpoint), trained=trained, finetune=options, finetune_history=history,
        rollouts=execution_path(policy),
    )  # fmt: skip
    record: dict[str, Any] = {
        "checkpoint": str(out.resolve()),
        "steps": len(history),
        "objective_first": history[0]["objective"],
        "objective_last": history[-1]["objective"],
        "rollouts": execution_path(policy),
        "options": {**options, "compile": tuning.compile},
    }
    for name, candidate in (("imitation", imitation), ("tuned", load_policy(out))):
        scores = [closed_loop_scores(candidate, size, closed_loop_trials, seed=closed_loop_seed) for size in closed_loop_robots]
        if scores:
            distances = {str(size): float(d.mean()) for size, (d, _, _) in zip(closed_loop_robots, scores)}
            record[f"{name}_interaction_ratio"] = finite_or_none(sum(float(ratio.mean()) for _, _, ratio in scores) / len(scores))
            record[f"{name}_final_distance"] = finite_or_none(sum(distances.values()) / len(scores))
            record[f"{name}_tracking_loss"] = finite_or_none(sum(float(loss.mean()) for _, loss, _ in scores) / len(scores))
            record[f"{name}_final_distance_per_robots"] = {size: finite_or_none(d) for size, d in distances.items()}
    record["wall_time_s"] = round(time.perf_counter() - begin, 3)
    return record
