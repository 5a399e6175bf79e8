"""``lemurs evaluate``: closed-loop evaluation of a checkpoint over team sizes (method §4).

For every team size ``n`` the learned policy and the task's expert are rolled out from the
same evaluation starts (``task.with_robots(n).sample_evaluation_initial(trials, generator)``)
over the horizon ``K·T`` (10 s by default): the expert by Euler integration of its closed
loop (``task.simulate_expert``), the policy with the robots' true dynamics ``ṗ = v, v̇ = u``
(``policy.rollout(..., dynamics="robots")``, the task's step, the communication graph
recomputed by the head at every step) whatever the policy was trained with: what is
reported is what the robots execute. A paper-structure policy trained on the desired flow
(``dynamics: desired``) also gets that flow's final distance as an extra, labelled result
(``desired_flow``). Both are batched over the trials and run under ``torch.no_grad``.

The task's no-interaction reference (``task.reference_control``, the expert without its
interaction terms) is rolled out from the same starts too. Metrics per team size, mean ± std over
the trials, come from the one table of them (:data:`lemurs.studies.metric_table.METRIC_TABLE`),
led by the **interaction ratio**: the robots' tracking error against the expert over the
reference's (1: no better than robots that ignore each other; 0: perfect imitation).

**What "goal" means.** Swapping: each robot's own goal slot ``p̄_i``; "reached" means every
robot ends within the tolerance of its slot. Flocking: every robot's goal is the origin at
rest, which a flock keeping its spacing (d = 1 m) cannot occupy with more than one robot; the
final distance is still each robot's distance to the origin, but "reached" means the team's
centroid ends within the tolerance of the origin (``--goal-reference auto`` chooses this
whenever all robots of a team share one goal position; ``robot`` or ``centroid`` force one).

Defaults: ``--collision-distance 0.1`` m (point robots), ``--goal-tolerance 0.2`` m.

Team sizes that cannot be evaluated are reported, not dropped: a fixed-size backbone (the
paper's MLP, GNN, GNNSA) only runs at its own training n, which is added when it is not
listed, and a task that rejects a size (odd n for swapping) is skipped with its own message.

The checkpoint may be given as its run directory (``runs/quickstart`` means its
``checkpoints/tuned.ckpt`` when the run has one, else its ``checkpoints/best.ckpt``). From the
command line every requested team size is checked before any work (exit 2 with one line).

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
:mod:`lemurs.studies.scalability`).

The parts: the inputs and their checks (:mod:`lemurs.studies.evaluation_inputs`), the rollouts
and metrics (here), the report (:mod:`lemurs.studies.evaluation_report`), the pictures
(:mod:`lemurs.studies.evaluation_pictures`) and the command line
(:mod:`lemurs.studies.evaluate_cli`).

Python::

    from lemurs.studies.evaluate import evaluate
    report = evaluate("runs/fixed_swapping-self_attention-s0/checkpoints/best.ckpt", robots=[4, 8], trials=5)
"""

from __future__ import annotations

import copy
import json
import math
import os
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import torch
from torch import Tensor

from lemurs.checkpoints import load_policy, read_checkpoint
from lemurs.files import atomic_write_text
from lemurs.head import PortHamiltonianPolicy
from lemurs.numbers import finite_or_none
from lemurs.registry import UnknownNameError
from lemurs.studies import metric_table
from lemurs.studies.evaluation_inputs import (
    EvaluationError,
    check_output_folder,
    check_team_sizes,
    claim_output_folder,
    default_team_sizes,
    resolve_checkpoint,
    unsupported_reason,
)
from lemurs.studies.evaluation_pictures import draw_pictures
from lemurs.studies.evaluation_report import format_markdown, jsonable
from lemurs.studies.metric_table import TeamRollouts
from lemurs.studies.metrics import (
    DEFAULT_COLLISION_DISTANCE,
    DEFAULT_ENERGY_TOLERANCE,
    DEFAULT_GOAL_TOLERANCE,
    GOAL_REFERENCES,
    policy_energy,
    policy_energy_rate,
    policy_matching_error,
    resolve_goal_reference,
    summarise,
)
from lemurs.tasks import TASKS, Task, create_task
from lemurs.tasks.distances import final_goal_distance
from lemurs.tasks.redraw import finite_expert_rollouts

#: Team sizes of an evaluation: the training size and teams up to 32 times larger.
DEFAULT_ROBOTS = (4, 12, 32, 64, 128)
DEFAULT_PLOT_ROBOTS = (4, 12)
REPORT_JSON = "evaluation.json"
REPORT_MARKDOWN = "evaluation.md"
#: The matching residual and dH/dt are evaluated at every MATCHING_STRIDE-th sample (and the last).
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


def expert_rollouts(task: Task, trials: int, steps: int, seed: int) -> tuple[Tensor, Tensor, Tensor]:
    """Evaluation starts and goals of ``task`` (seeded) and the expert's rollouts from them.

    A start whose expert trajectory is not finite (two robots exactly coincident) is
    redrawn by the dataset generator's policy (:func:`lemurs.tasks.redraw.finite_expert_rollouts`,
    method §2.4): a bounded number of rounds, then a clear error.

    Shapes:
        output: state, goal ``[trials, n, 4]``; expert ``[steps + 1, trials, n, 4]``
    """
    generator = torch.Generator().manual_seed(int(seed))
    state, goal, expert, _ = finite_expert_rollouts(task, trials, steps, generator, evaluation=True)
    return state, goal, expert


#: The measures every team size's entry of ``evaluation.json`` carries at its top level (trial means).
HEADLINE_METRICS = ("interaction_ratio", "tracking_error", "reference_tracking_error", "close_pairs", "expert_close_pairs")

#: Mean neighbours per robot at the start above which an evaluation warns of its cost.
CROWDED_START_NEIGHBOURS = 64


def start_neighbours(task: Task, state: Tensor) -> float:
    """Mean number of neighbours per robot (self excluded) in the graph of ``state`` ``[B, n, 4]``."""
    graph = task.graph(state)
    return graph.edge_index.shape[1] / graph.num_nodes - 1.0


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
    (metric names and definitions: :data:`lemurs.studies.metric_table.METRIC_TABLE`).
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

    neighbours = start_neighbours(task, state)
    if neighbours > CROWDED_START_NEIGHBOURS:
        hint = (
            f"; --task-option evaluation_spread=density keeps the {task.name} starts' 4-robot density"
            if "density" in getattr(task, "evaluation_spreads", ())
            else ""
        )
        warnings.warn(
            f"n = {robots}: each robot starts with {neighbours:.0f} neighbours on average (the graph of the "
            f"evaluation starts), so the learned rollout's neighbourhoods are that large: time and memory grow "
            f"with n·|S_i|² for attention backbones{hint}",
            stacklevel=2,
        )

    phase("reference")
    start = time.perf_counter()
    with torch.no_grad():
        reference_rollout = task.simulate_expert(state, goal, steps, control=task.reference_control)
    timing["reference"] = time.perf_counter() - start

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
    energy_rate = policy_energy_rate(policy, learned, goal, stride=matching_stride)
    rollouts = TeamRollouts(
        learned, expert, goal, energy, matching, collision_distance, goal_tolerance, reference, energy_tolerance,
        energy_rate, reference_rollout,
    )
    per_trial = metric_table.per_trial(rollouts)
    nan = torch.full((trials,), float("nan"))
    timing["metrics"] = time.perf_counter() - start
    metrics = {name: summarise(values) for name, values in per_trial.items()}
    record = {
        "robots": robots,
        "status": "evaluated",
        "reason": None,
        # the headline measures of this team size (means over the trials; see "metrics")
        **{name: metrics[name]["mean"] for name in HEADLINE_METRICS},
        "goal_reference": reference,
        "start_neighbours": round(neighbours, 3),
        "metrics": metrics,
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


def _check_sizes(values: Sequence[int], what: str) -> list[int]:
    sizes: list[int] = []
    for value in values:
        if isinstance(value, bool) or not isinstance(value, int):
            raise EvaluationError(f"{what} must be integers (team sizes), got {value!r}")
        if value not in sizes:
            sizes.append(value)
    if not sizes:
        raise EvaluationError(f"{what} must name at least one team size, e.g. 4 12 32 64 128")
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
# The evaluation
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
    task_options: dict[str, Any] | None = None,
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
            (:mod:`lemurs.studies.metrics`).
        progress: a tqdm progress bar on stderr.
        write: write ``evaluation.json``, ``evaluation.md`` and the pictures.
        strict: refuse (``EvaluationError``) a team size the policy cannot run instead of
            reporting it as skipped.
        overwrite: write into ``out`` (or the default folder) even if it holds an evaluation.
        task_options: task options to change for this evaluation (the report's ``task_config``
            holds the result), e.g. ``{"evaluation_spread": "density"}`` for flocking starts that
            keep their density at every team size.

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
    if task_options:
        options = {**policy.task.config, **task_options}
        unknown = sorted(set(options) - set(policy.task.config))
        if unknown:
            raise EvaluationError(
                f"unknown task option(s) {', '.join(unknown)} for {policy.task.name}; "
                f"valid options: {', '.join(k for k in policy.task.config if k not in ('name', 'robots'))}"
            )
        if options["robots"] != policy.task.num_robots:
            raise EvaluationError("the team sizes are --robots, not a task option")
        if source is None:
            policy = copy.deepcopy(policy)  # the caller's policy keeps its task
        try:
            policy.use_task(create_task(**options))
        except ValueError as error:
            raise EvaluationError(str(error)) from error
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
            def evaluate_size(size: int) -> TeamSizeEvaluation:  # a picture-only team size: one trial
                return evaluate_team_size(policy, size, trials=1, steps=steps, seed=seed)

            files.update(draw_pictures(policy, evaluations, evaluate_size, plot_sizes, steps, seed, out_dir, plots, gif, notes, progress))
        report["files"] = files
        report["wall_time_s"] = round(time.perf_counter() - began, 3)
        report["files"]["json"] = REPORT_JSON
        report["files"]["markdown"] = REPORT_MARKDOWN
        atomic_write_text(out_dir / REPORT_MARKDOWN, format_markdown(report))
        atomic_write_text(out_dir / REPORT_JSON, json.dumps(jsonable(report), indent=2) + "\n")
    else:
        report["wall_time_s"] = round(time.perf_counter() - began, 3)
    return jsonable(report)


__all__ = [
    "DEFAULT_PLOT_ROBOTS",
    "DEFAULT_ROBOTS",
    "EvaluationError",
    "REPORT_JSON",
    "REPORT_MARKDOWN",
    "TeamSizeEvaluation",
    "default_output_dir",
    "evaluate",
    "evaluate_team_size",
    "expert_rollouts",
    "format_markdown",
    "steps_for_horizon",
    "unsupported_reason",
]
