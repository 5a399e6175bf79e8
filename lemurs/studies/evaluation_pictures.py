"""The pictures of ``lemurs evaluate --plots / --gif``: expert and learned trajectories side by
side (paper Fig. 2), the energy along the learned rollouts, the attention of one robot, GIFs."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Mapping

import torch

from lemurs.studies.evaluation_inputs import unsupported_reason


def draw_pictures(
    policy: Any,
    evaluations: Mapping[int, Any],
    evaluate_size: Callable[[int], Any],
    plot_sizes: list[int],
    steps: int,
    seed: int,
    out_dir: Path,
    plots: bool,
    gif: bool,
    notes: list[str],
    progress: bool,
) -> dict[str, Any]:
    """Trajectory PNGs, the energy plot, the attention picture and GIFs; their names relative to ``out_dir``.

    ``evaluations`` are the evaluated team sizes (:class:`lemurs.studies.evaluate.TeamSizeEvaluation`);
    a picture-only team size is evaluated by ``evaluate_size(n)`` (one trial). Team sizes the
    policy cannot run are noted in ``notes`` and left out.
    """
    from tqdm.auto import tqdm

    from lemurs.studies import figures

    files: dict[str, Any] = {}
    supported = []
    for size in plot_sizes:
        reason = unsupported_reason(policy, size)
        if reason is None:
            supported.append(size)
        else:
            notes.append(f"no pictures for n = {size}: {reason}")
    if not supported and unsupported_reason(policy, policy.task.num_robots) is None:
        supported = [policy.task.num_robots]
        notes.append(f"pictures drawn for the training team size n = {policy.task.num_robots} instead")
    task_name, backbone = policy.task.name, policy.backbone_name
    trained = policy.task.num_robots
    for size in tqdm(supported, desc="pictures", unit="size", disable=not progress, leave=False):
        evaluation = evaluations.get(size)
        if evaluation is None:  # a picture-only team size: one trial
            evaluation = evaluate_size(size)
        expert, learned, goal = evaluation.expert[:, 0], evaluation.learned[:, 0], evaluation.goal[0]
        loss = evaluation.record["trials"]["loss_per_robot"][0]
        horizon = steps * policy.task.step
        title = f"{task_name}, n = {size} (trained with {trained}), {horizon:g} s, evaluation seed {seed}, trial 0"
        learned_label = f"learned ({backbone})" + (f", test loss / n = {loss:.3g}" if loss is not None else ", diverged")
        if plots:
            name = f"trajectories-n{size}.png"
            figures.plot_expert_and_learned(expert, learned, goal, out_dir / name, title=title, learned_label=learned_label)
            files.setdefault("trajectories", {})[str(size)] = name
            if "attention" not in files:
                snapshot = figures.attention_snapshot(policy, learned, goal)
                if snapshot is not None:
                    name = f"attention-n{size}.png"
                    moment = snapshot["time_index"] * policy.task.step
                    figures.plot_attention(
                        snapshot["positions"],
                        snapshot["ego"],
                        snapshot["members"],
                        snapshot["maps"],
                        out_dir / name,
                        goal=goal,
                        title=f"{task_name}, n = {size}: attention of robot {snapshot['ego']} at t = {moment:.2f} s "
                        "(its largest neighbourhood in the learned rollout, trial 0)",
                    )
                    files["attention"] = name
        if gif:
            name = f"rollout-n{size}.gif"
            figures.animate_expert_and_learned(expert, learned, goal, out_dir / name, step=policy.task.step, title=title)
            files.setdefault("gif", {})[str(size)] = name
    if plots and evaluations:
        step = policy.task.step
        name = "energy.png"
        figures.plot_energy(
            torch.arange(steps + 1) * step,
            {size: e.energy for size, e in evaluations.items()},
            {size: (e.matching_index * step, e.matching) for size, e in evaluations.items()},
            out_dir / name,
            title=f"{task_name}, {backbone} trained with n = {trained}: learned rollouts",
        )
        files["energy"] = name
    return files


__all__ = ["draw_pictures"]
