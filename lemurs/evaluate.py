"""``lemurs evaluate``: closed-loop evaluation of a checkpoint over team sizes (spec §4).

For every team size ``n`` the learned policy and the task's expert are rolled out from the
same evaluation starts (``task.with_robots(n).sample_evaluation_initial(trials, generator)``)
over the horizon ``K·T`` (10 s by default): the expert by Euler integration of its closed
loop (``task.simulate_expert``), the policy with the robots' true dynamics ``ṗ = v, v̇ = u``
(``policy.rollout(..., dynamics="robots")``, the task's step, the communication graph
recomputed by the head at every step) whatever the policy was trained with: what is
reported is what the robots execute. A paper-structure policy trained on the desired flow
(``dynamics: desired``) also gets that flow's final distance as an extra, labelled result
(``desired_flow``). Both are batched over the trials and run under ``torch.no_grad``.

Metrics per team size, mean ± std over the trials (see :mod:`lemurs.metrics` and the one
table of them, :data:`lemurs.metric_table.METRIC_TABLE`): test loss normalised by n, final distance to the goal (learned and
expert), goal reached within ``--goal-tolerance``, minimum inter-robot distance and close
pairs below ``--collision-distance`` (learned and expert), the fraction of steps along which
the learned energy H does not increase, and the mean matching-condition residual.

**What "goal" means.** Swapping: each robot's own goal slot ``p̄_i``; "reached" means every
robot ends within the tolerance of its slot. Flocking: every robot's goal is the origin at
rest, which a flock keeping its spacing (d = 1 m) cannot occupy with more than one robot; the
final distance is still each robot's distance to the origin, but "reached" means the team's
centroid ends within the tolerance of the origin (``--goal-reference auto`` chooses this
whenever all robots of a team share one goal position; ``robot`` or ``centroid`` force one).

Defaults: ``--collision-distance 0.1`` m (point robots; a margin of the order of a small
robot's radius — the release experts themselves come within 0.1 m: about one pair per
4-robot swapping trial), ``--goal-tolerance 0.2`` m (the release swapping expert ends every
robot within 0.2 m at n ≤ 8 over 10 s; larger teams need longer than 10 s).

Team sizes that cannot be evaluated are reported, not dropped: a fixed-size backbone (the
paper's MLP, GNN, GNNSA) only runs at its own training n, which is added when it is not
listed, and a task that rejects a size (odd n for swapping) is skipped with its own message.

The checkpoint may be given as its run directory (``runs/quickstart`` means its
``checkpoints/best.ckpt``). From the command line every requested team size is checked before
any work: a size the policy cannot run is a one-line error (exit 2).

Outputs in ``--out`` (default ``<run_dir>/evaluation/`` for a checkpoint in
``<run_dir>/checkpoints/``, else ``evaluation/`` next to the checkpoint). A new evaluation never
replaces an earlier one: the default folder is numbered (``evaluation-2``, … when taken), and an
``--out`` folder that already holds an ``evaluation.json`` is refused unless ``--overwrite``.
Files: ``evaluation.json``
and ``evaluation.md``; with ``--plots`` ``trajectories-n{n}.png`` (expert and learned side
by side, paper Fig. 2), ``energy.png`` and, for attention backbones, ``attention-n{n}.png``;
with ``--gif`` ``rollout-n{n}.gif``. Only these names are written; checkpoints and other
files of a run directory are never touched.

``lemurs evaluate --scalability SWEEP_DIR`` evaluates every run of a sweep instead (see
:mod:`lemurs.scalability`).

Python::

    from lemurs.evaluate import evaluate
    report = evaluate("runs/fixed_swapping-self_attention-s0/checkpoints/best.ckpt", robots=[4, 8], trials=5)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import torch
from torch import Tensor

from lemurs.checkpoints import CheckpointError, read_checkpoint, load_policy
from lemurs.evaluation_inputs import (
    EvaluationError,
    check_output_folder,
    check_team_sizes,
    claim_output_folder,
    default_team_sizes,
    resolve_checkpoint,
)
from lemurs.files import atomic_write_text
from lemurs.head import PortHamiltonianPolicy
from lemurs import metric_table
from lemurs.metric_table import TeamRollouts
from lemurs.metrics import (
    DEFAULT_COLLISION_DISTANCE,
    DEFAULT_ENERGY_TOLERANCE,
    DEFAULT_GOAL_TOLERANCE,
    GOAL_REFERENCES,
    final_goal_distance,
    finite_or_none,
    policy_energy,
    policy_matching_error,
    resolve_goal_reference,
    summarise,
)
from lemurs.registry import UnknownNameError
from lemurs.tasks import TASKS, Task
from lemurs.tasks.redraw import finite_expert_rollouts

DEFAULT_ROBOTS = (4, 8, 16, 32, 64)
DEFAULT_PLOT_ROBOTS = (4, 12)
REPORT_JSON = "evaluation.json"
REPORT_MARKDOWN = "evaluation.md"
#: The matching residual is evaluated at every MATCHING_STRIDE-th sample (and the last).
MATCHING_STRIDE = 5

@dataclass
class TeamSizeEvaluation:
    """The rollouts and metrics of one team size.

    Shapes:
        state, goal: ``[trials, n, 4]``; expert, learned: ``[steps + 1, trials, n, 4]``;
        energy: ``[steps + 1, trials]``; matching: ``[S, trials, n]`` at the samples ``matching_index`` ``[S]``
    """

    robots: int
    record: dict[str, Any]
    state: Tensor | None = None
    goal: Tensor | None = None
    expert: Tensor | None = None
    learned: Tensor | None = None
    energy: Tensor | None = None
    matching: Tensor | None = None
    matching_index: Tensor | None = None
    timing: dict[str, float] = field(default_factory=dict)


# ---------------------------------------------------------------------------------------
# Pieces
# ---------------------------------------------------------------------------------------


def default_output_dir(checkpoint: str | os.PathLike) -> Path:
    """``<run_dir>/evaluation`` for ``<run_dir>/checkpoints/X.ckpt``, else ``evaluation/`` beside the file."""
    checkpoint = Path(checkpoint)
    parent = checkpoint.parent
    if parent.name == "checkpoints":
        return parent.parent / "evaluation"
    return parent / "evaluation"


def steps_for_horizon(task: Task, horizon: float | None) -> int:
    """Euler steps of ``task.step`` covering ``horizon`` seconds (default ``K·T``, 250 steps = 10 s)."""
    if horizon is None:
        return int(task.samples)
    if isinstance(horizon, bool) or not isinstance(horizon, (int, float)) or not math.isfinite(horizon) or horizon <= 0:
        raise EvaluationError(f"horizon must be a positive number of seconds, got {horizon!r}")
    steps = int(round(horizon / task.step))
    if steps < 1:
        raise EvaluationError(f"horizon {horizon} s is shorter than one step of the task ({task.step} s)")
    return steps


def unsupported_reason(policy: PortHamiltonianPolicy, robots: int) -> str | None:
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


def expert_rollouts(task: Task, trials: int, steps: int, seed: int) -> tuple[Tensor, Tensor, Tensor]:
    """Evaluation starts and goals of ``task`` (seeded) and the expert's rollouts from them.

    A start whose expert trajectory is not finite (two robots exactly coincident) is
    redrawn by the dataset generator's policy (:func:`lemurs.tasks.redraw.finite_expert_rollouts`,
    spec §2.4): a bounded number of rounds, then a clear error.

    Shapes:
        output: state, goal ``[trials, n, 4]``; expert ``[steps + 1, trials, n, 4]``
    """
    generator = torch.Generator().manual_seed(int(seed))
    state, goal, expert, _ = finite_expert_rollouts(task, trials, steps, generator, evaluation=True)
    return state, goal, expert


def evaluate_team_size(
    policy: PortHamiltonianPolicy,
    robots: int,
    *,
    trials: int = 10,
    steps: int | None = None,
    seed: int = 0,
    collision_distance: float = DEFAULT_COLLISION_DISTANCE,
    goal_tolerance: float = DEFAULT_GOAL_TOLERANCE,
    goal_reference: str = "auto",
    energy_tolerance: float = DEFAULT_ENERGY_TOLERANCE,
    matching_stride: int = MATCHING_STRIDE,
    progress: Any = None,
) -> TeamSizeEvaluation:
    """Roll out the expert and ``policy`` with ``robots`` robots and compute every metric.

    Both rollouts start from the same ``trials`` seeded evaluation starts and run ``steps``
    steps of the task's T (default ``K``); the learned one under ``torch.no_grad`` with the
    robots' dynamics, batched over the trials. ``progress`` is an optional tqdm bar whose
    postfix shows the phase.

    Returns a :class:`TeamSizeEvaluation` whose ``record`` is the JSON entry of this size:
    ``{"robots", "status": "evaluated" | "skipped", "reason", "goal_reference", "metrics":
    {name: mean/std/min/max/count/total}, "trials": {name: [per-trial values]}, "timing_s"}``
    (metric names and definitions: :data:`lemurs.metric_table.METRIC_TABLE`).
    """
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise EvaluationError(f"trials must be a positive integer, got {trials!r}")
    if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int) or steps < 1):
        raise EvaluationError(f"steps must be a positive integer, got {steps!r}")
    reason = unsupported_reason(policy, robots)
    if reason is not None:
        return TeamSizeEvaluation(robots, {"robots": robots, "status": "skipped", "reason": reason})
    task = policy.task_for(robots)
    steps = int(task.samples) if steps is None else int(steps)
    timing: dict[str, float] = {}

    def phase(name: str) -> None:
        if progress is not None:
            progress.set_postfix_str(f"n={robots}: {name}")

    phase("expert")
    start = time.perf_counter()
    state, goal, expert = expert_rollouts(task, trials, steps, seed)
    timing["expert"] = time.perf_counter() - start

    phase("learned")
    start = time.perf_counter()
    was_training = policy.training
    policy.eval()
    with torch.no_grad():
        learned = policy.rollout(state, goal, steps, dynamics="robots")
        desired = None
        if policy.dynamics == "desired" and not policy.matched:  # extra: the flow it was trained on
            desired = policy.rollout(state, goal, steps, dynamics="desired")
    policy.train(was_training)
    timing["learned"] = time.perf_counter() - start

    phase("metrics")
    start = time.perf_counter()
    reference = resolve_goal_reference(goal_reference, goal)
    energy = policy_energy(policy, learned, goal)
    matching_index, matching = policy_matching_error(policy, learned, goal, stride=matching_stride)
    rollouts = TeamRollouts(
        learned, expert, goal, energy, matching, collision_distance, goal_tolerance, reference, energy_tolerance
    )
    per_trial = metric_table.per_trial(rollouts)
    nan = torch.full((trials,), float("nan"))
    timing["metrics"] = time.perf_counter() - start
    record = {
        "robots": robots,
        "status": "evaluated",
        "reason": None,
        "goal_reference": reference,
        "metrics": {name: summarise(values) for name, values in per_trial.items()},
        "trials": {name: [finite_or_none(v) for v in values.tolist()] for name, values in per_trial.items()},
        "timing_s": {name: round(value, 4) for name, value in timing.items()},
    }
    if desired is not None:
        desired_diverged = ~torch.isfinite(desired).all(dim=(0, 2, 3))
        desired_final = torch.where(desired_diverged, nan, final_goal_distance(desired, goal)[0].to(nan.dtype))
        record["desired_flow"] = {
            "what": "the desired flow ẋ = (J − R)∇H the policy was trained on, not what the robots execute",
            "final_distance": summarise(desired_final),
        }
    return TeamSizeEvaluation(robots, record, state, goal, expert, learned, energy, matching, matching_index, timing)


def _jsonable(value: Any) -> Any:
    """``value`` with tuples as lists, paths as strings and non-finite floats as ``None``."""
    if isinstance(value, dict):
        return {str(key): _jsonable(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(item) for item in value]
    if isinstance(value, float):
        return finite_or_none(value)
    if isinstance(value, (str, int, bool)) or value is None:
        return value
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, Tensor) and value.numel() == 1:
        return _jsonable(value.item())
    return repr(value)


def _check_sizes(values: Sequence[int], what: str) -> list[int]:
    sizes: list[int] = []
    for value in values:
        if isinstance(value, bool) or not isinstance(value, int):
            raise EvaluationError(f"{what} must be integers (team sizes), got {value!r}")
        if value not in sizes:
            sizes.append(value)
    if not sizes:
        raise EvaluationError(f"{what} must name at least one team size, e.g. 4 8 16 32 64")
    return sizes


def _load(checkpoint: str | os.PathLike | PortHamiltonianPolicy) -> tuple[PortHamiltonianPolicy, str | None, dict[str, Any]]:
    if isinstance(checkpoint, PortHamiltonianPolicy):
        return checkpoint, None, {}
    if not isinstance(checkpoint, (str, os.PathLike)):
        raise EvaluationError(f"checkpoint must be a file path or a PortHamiltonianPolicy, got {type(checkpoint).__name__}")
    stored = read_checkpoint(checkpoint)
    metadata = {key: value for key, value in stored["hyper_parameters"].items() if key != "policy_config"}
    return load_policy(checkpoint), os.fspath(checkpoint), metadata


def _check_task(policy: PortHamiltonianPolicy, task: str | None, source: str | None) -> None:
    if task is None:
        return
    try:
        expected = TASKS.resolve(task)
    except UnknownNameError as error:
        raise EvaluationError(str(error)) from None
    if expected != policy.task.name:
        where = f"checkpoint {source!r}" if source else "the policy"
        raise EvaluationError(
            f"{where} was trained on task {policy.task.name!r}, not {expected!r}; "
            f"pass --task {policy.task.name} or leave --task out"
        )


# ---------------------------------------------------------------------------------------
# The verb
# ---------------------------------------------------------------------------------------


def evaluate(
    checkpoint: str | os.PathLike | PortHamiltonianPolicy,
    robots: Sequence[int] | None = DEFAULT_ROBOTS,
    trials: int = 10,
    horizon: float | None = None,
    seed: int = 0,
    *,
    task: str | None = None,
    out: str | os.PathLike | None = None,
    plots: bool = False,
    gif: bool = False,
    plot_robots: Sequence[int] | None = DEFAULT_PLOT_ROBOTS,
    collision_distance: float = DEFAULT_COLLISION_DISTANCE,
    goal_tolerance: float = DEFAULT_GOAL_TOLERANCE,
    goal_reference: str = "auto",
    energy_tolerance: float = DEFAULT_ENERGY_TOLERANCE,
    progress: bool = True,
    write: bool = True,
    strict: bool = False,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Evaluate a checkpoint (or a policy) in closed loop over team sizes; see the module docstring.

    Args:
        checkpoint: a checkpoint path (``lemurs fit`` or :func:`lemurs.checkpoints.save_policy`),
            a run directory (its ``checkpoints/best.ckpt``) or a :class:`~lemurs.head.PortHamiltonianPolicy`.
        robots: team sizes to evaluate (``None``: the defaults, a fixed-size backbone's own size).
        trials: rollouts per team size (batched), from seeded evaluation starts.
        horizon: seconds to simulate (default the task's ``K·T`` = 10 s).
        seed: seed of the evaluation starts (the same for every team size).
        task: the task the checkpoint must have been trained on (an error otherwise).
        out: output folder (default: see :func:`default_output_dir`; required for a policy object
            when ``write``).
        plots: write ``trajectories-n{n}.png`` for ``plot_robots``, ``energy.png`` and the attention picture.
        gif: write ``rollout-n{n}.gif`` for ``plot_robots``.
        collision_distance, goal_tolerance, goal_reference, energy_tolerance: metric options
            (:mod:`lemurs.metrics`).
        progress: a tqdm progress bar on stderr.
        write: write ``evaluation.json``, ``evaluation.md`` and the pictures.
        strict: refuse (``EvaluationError``) a team size the policy cannot run instead of
            reporting it as skipped.
        overwrite: write into ``out`` (or the default folder) even if it holds an evaluation.

    Returns:
        the report (the contents of ``evaluation.json``).

    Raises:
        CheckpointError: missing, corrupt or foreign checkpoint file.
        EvaluationError: task mismatch, bad option values, output folder that is a file.
    """
    began = time.perf_counter()
    if isinstance(checkpoint, (str, os.PathLike)):
        checkpoint = resolve_checkpoint(checkpoint)
    policy, source, metadata = _load(checkpoint)
    _check_task(policy, task, source)
    sizes = _check_sizes(default_team_sizes(policy, robots, DEFAULT_ROBOTS), "robots")
    plot_sizes = _check_sizes(default_team_sizes(policy, plot_robots, DEFAULT_PLOT_ROBOTS), "plot_robots") if (plots or gif) else []
    if strict:
        check_team_sizes(policy, sizes, "--robots")
        check_team_sizes(policy, plot_sizes, "--plot-robots")
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise EvaluationError(f"trials must be a positive integer, got {trials!r}")
    if goal_reference not in GOAL_REFERENCES:
        raise EvaluationError(f"unknown goal reference {goal_reference!r}; valid choices: {', '.join(GOAL_REFERENCES)}")
    for name, value in (("collision distance", collision_distance), ("goal tolerance", goal_tolerance)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
            raise EvaluationError(f"{name} must be a non-negative number of metres, got {value!r}")
    steps = steps_for_horizon(policy.task, horizon)
    trained = policy.task.num_robots
    notes: list[str] = []
    if not policy.any_team_size and trained not in sizes:
        sizes.append(trained)
        notes.append(f"n = {trained} added: backbone {policy.backbone_name!r} runs at its training team size only")
    out_dir: Path | None = None
    if write:
        if out is None and source is None:
            raise EvaluationError("out is required to write the report of a policy object (no checkpoint path to put it beside)")
        out_dir = Path(out) if out is not None else default_output_dir(source)
        check_output_folder(out_dir, REPORT_JSON, overwrite or out is None)

    from tqdm.auto import tqdm

    bar = tqdm(total=len(sizes), desc="evaluate", unit="size", disable=not progress, leave=False)
    evaluations: dict[int, TeamSizeEvaluation] = {}
    records: list[dict[str, Any]] = []
    try:
        for size in sizes:
            evaluation = evaluate_team_size(
                policy,
                size,
                trials=trials,
                steps=steps,
                seed=seed,
                collision_distance=collision_distance,
                goal_tolerance=goal_tolerance,
                goal_reference=goal_reference,
                energy_tolerance=energy_tolerance,
                progress=bar if progress else None,
            )
            records.append(evaluation.record)
            if evaluation.record["status"] == "evaluated":
                evaluations[size] = evaluation
            bar.update(1)
    finally:
        bar.close()

    references = {record.get("goal_reference") for record in records if record["status"] == "evaluated"}
    if "centroid" in references:
        notes.append(
            "all robots of a team share one goal position (flocking: the origin at rest): final distances are "
            "each robot's distance to it, and 'goal reached' means the team's centroid ends within the tolerance of it"
        )
    report: dict[str, Any] = {
        "checkpoint": source,
        "task": policy.task.name,
        "task_config": dict(policy.task.config),
        "backbone": policy.backbone_name,
        "trained_robots": trained,
        "any_team_size": policy.any_team_size,
        "parameters": policy.num_parameters(),
        "policy_config": policy.config,
        "checkpoint_metadata": metadata,
        "settings": {
            "robots": sizes,
            "trials": trials,
            "horizon_s": steps * policy.task.step,
            "steps": steps,
            "step_s": policy.task.step,
            "seed": seed,
            "collision_distance_m": float(collision_distance),
            "goal_tolerance_m": float(goal_tolerance),
            "goal_reference": goal_reference,
            "energy_tolerance": energy_tolerance,
            "dynamics": "robots",
            "trained_dynamics": policy.dynamics,
            "structure": policy.structure,
            "solver": policy.solver,
        },
        "definitions": metric_table.definitions(),
        "team_sizes": records,
        "missing": {str(r["robots"]): r["reason"] for r in records if r["status"] != "evaluated"},
        "notes": notes,
        "files": {},
        "out": None,
    }
    if out_dir is not None:
        if out is None and not overwrite:
            out_dir = claim_output_folder(out_dir)  # evaluation, evaluation-2, ...: never an earlier one
        out_dir.mkdir(parents=True, exist_ok=True)
        report["out"] = str(out_dir)
        files: dict[str, Any] = {}
        if plots or gif:
            files.update(_pictures(policy, evaluations, plot_sizes, steps, seed, out_dir, plots, gif, notes, progress))
        report["files"] = files
        report["wall_time_s"] = round(time.perf_counter() - began, 3)
        report["files"]["json"] = REPORT_JSON
        report["files"]["markdown"] = REPORT_MARKDOWN
        atomic_write_text(out_dir / REPORT_MARKDOWN, format_markdown(report))
        atomic_write_text(out_dir / REPORT_JSON, json.dumps(_jsonable(report), indent=2) + "\n")
    else:
        report["wall_time_s"] = round(time.perf_counter() - began, 3)
    return _jsonable(report)


def _pictures(
    policy: PortHamiltonianPolicy,
    evaluations: dict[int, TeamSizeEvaluation],
    plot_sizes: list[int],
    steps: int,
    seed: int,
    out_dir: Path,
    plots: bool,
    gif: bool,
    notes: list[str],
    progress: bool,
) -> dict[str, Any]:
    """Trajectory PNGs, the energy plot, the attention picture and GIFs (names relative to ``out_dir``)."""
    from tqdm.auto import tqdm

    from lemurs import figures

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
            evaluation = evaluate_team_size(policy, size, trials=1, steps=steps, seed=seed)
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


# ---------------------------------------------------------------------------------------
# Markdown
# ---------------------------------------------------------------------------------------

def format_cell(summary: dict[str, Any] | None, kind: str) -> str:
    """``mean ± std`` of a :func:`lemurs.metrics.summarise` dict (``–`` when nothing is finite)."""
    if not summary or summary.get("mean") is None:
        return "–"
    mean, std = summary["mean"], summary.get("std") or 0.0
    if kind == "percent":
        return f"{100 * mean:.0f} %"
    if kind == "diverged":
        return f"{round(mean * summary['total'])}/{summary['total']}"
    text = f"{mean:.3g} ± {std:.2g}" if kind == "float" else f"{mean:.1f} ± {std:.1f}"
    if summary["count"] < summary["total"]:
        text += f" ({summary['count']}/{summary['total']})"
    return text


def evaluation_rows(report: dict[str, Any]) -> list[dict[str, str]]:
    """One table row per team size (skipped sizes say so)."""
    rows = []
    for record in report["team_sizes"]:
        row = {"n": str(record["robots"])}
        columns = metric_table.table_columns()
        if record["status"] != "evaluated":
            for header, _, _ in columns:
                row[header] = "skipped" if header == columns[0][0] else ""
        else:
            for header, metric, kind in columns:
                row[header] = format_cell(record["metrics"].get(metric), kind)
        rows.append(row)
    return rows


def format_markdown(report: dict[str, Any]) -> str:
    """The report as markdown: settings, the table, missing team sizes, notes and files."""
    from lemurs.bench import format_table

    settings = report["settings"]
    lines = [
        f"# Evaluation: {report['task']}, {report['backbone']} trained with n = {report['trained_robots']}",
        "",
        f"- checkpoint: `{report['checkpoint']}`" if report.get("checkpoint") else "- checkpoint: (policy object)",
        f"- parameters: {report['parameters']}; works for any team size: {'yes' if report['any_team_size'] else 'no'}",
        f"- {settings['trials']} trials per team size from seeded evaluation starts (seed {settings['seed']}); "
        f"horizon {settings['horizon_s']:g} s = {settings['steps']} steps of {settings['step_s']:g} s; "
        f"learned rollouts: what the robots execute (ṗ = v, v̇ = u), {settings['solver']} solver; "
        f"head structure {settings.get('structure', 'paper')}, trained on the {settings.get('trained_dynamics', 'robots')} dynamics",
        f"- close pairs: closer than {settings['collision_distance_m']:g} m; goal reached: within "
        f"{settings['goal_tolerance_m']:g} m (goal reference: {settings['goal_reference']})",
        "- cells: mean ± std over trials; (k/N) when only k of N trials are finite",
        "",
        format_table(evaluation_rows(report)),
        "",
    ]
    desired = [r for r in report["team_sizes"] if r.get("desired_flow")]
    if desired:
        lines += ["## Desired flow (extra: not what the robots execute)", ""]
        lines += [
            f"- n = {r['robots']}: final distance {format_cell(r['desired_flow']['final_distance'], 'float')} m "
            "under ẋ = (J − R)∇H, the flow this policy was trained on"
            for r in desired
        ]
        lines.append("")
    if report["missing"]:
        lines += ["## Missing team sizes", ""]
        lines += [f"- n = {n}: {reason}" for n, reason in report["missing"].items()]
        lines.append("")
    if report["notes"]:
        lines += ["## Notes", ""]
        lines += [f"- {note}" for note in report["notes"]]
        lines.append("")
    lines += ["## Definitions", ""]
    lines += [f"- `{name}`: {text}" for name, text in report["definitions"].items()]
    lines.append("")
    pictures = {k: v for k, v in report.get("files", {}).items() if k not in {"json", "markdown"}}
    if pictures:
        lines += ["## Pictures", ""]
        for kind, value in pictures.items():
            names = value.values() if isinstance(value, dict) else [value]
            lines += [f"- {kind}: " + ", ".join(f"[{name}]({name})" for name in names)]
        lines.append("")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit code 2)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="lemurs evaluate",
        description="Closed-loop evaluation of a checkpoint over team sizes (expert vs learned), "
        "or of every run of a sweep with --scalability. A new evaluation never overwrites an earlier one: "
        "the default folder <run_dir>/evaluation is numbered evaluation-2, ... when taken, and an --out "
        "folder that holds an evaluation is refused unless --overwrite.",
    )
    parser.add_argument("checkpoint", nargs="?", help="checkpoint file (lemurs fit's checkpoints/best.ckpt, or save_policy's), or a run directory (its best checkpoint)")
    parser.add_argument("--scalability", metavar="SWEEP_DIR", help="evaluate every run of a sweep and plot test loss / n (paper Fig. 3)")
    parser.add_argument("--robots", type=int, nargs="+", default=None, metavar="N", help="team sizes, checked before any work (default 4 8 16 32 64; a fixed-size backbone: its training size)")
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
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's own)")
    parser.add_argument("--no-progress", "--no_progress", dest="no_progress", action="store_true", help="no progress bar")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``lemurs evaluate``: 0 done, 1 nothing could be evaluated, 2 bad input (one-line error)."""
    parser = build_parser()
    try:
        args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as stop:
        return int(stop.code or 0)
    prog = parser.prog
    if args.threads is not None:
        if args.threads < 1:
            print(f"{prog}: error: --threads must be at least 1, got {args.threads}", file=sys.stderr)
            return 2
        torch.set_num_threads(args.threads)
    try:
        if args.scalability:
            if args.checkpoint:
                raise EvaluationError("pass either a checkpoint or --scalability SWEEP_DIR, not both")
            from lemurs.scalability import format_markdown as scalability_markdown
            from lemurs.scalability import scalability

            result = scalability(
                args.scalability,
                robots=args.robots or list(DEFAULT_ROBOTS),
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
            )
            print(scalability_markdown(result))
            print(f"\nwrote {result['out']}/ (scalability.json, scalability.csv, scalability.md, scalability.png)")
            return 0 if result["rows"] else 1
        if not args.checkpoint:
            raise EvaluationError("a checkpoint path is required (or --scalability SWEEP_DIR)")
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
