"""The table of evaluation metrics: a metric is added here, and only here.

Every entry of :data:`METRIC_TABLE` names a per-trial metric of ``lemurs evaluate``, its
definition (the report's ``definitions``), how it is computed from the rollouts of one team
size, its column in ``evaluation.md`` (if any, with the cell format) and whether the
scalability study averages it over seeds (:mod:`lemurs.studies.scalability`). The evaluation, its
markdown table and the scalability aggregation all read this table when they run, in its
order.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Callable

import torch
from torch import Tensor

from lemurs.studies.metrics import (
    energy_nonincreasing_fraction,
    energy_rate_nonpositive_fraction,
    goal_reached,
    proximity,
    trajectory_loss,
)
from lemurs.tasks.distances import final_goal_distance, interaction_ratio, tracking_error

#: Cell formats of the markdown table (see :func:`lemurs.studies.evaluation_report.format_cell`).
CELL_KINDS = ("float", "percent", "count", "diverged")


@dataclass
class TeamRollouts:
    """What the metrics of one team size are computed from (``trials`` rollouts each).

    Shapes:
        learned, expert, reference: ``[steps + 1, trials, n, 4]`` (reference: the task's
        no-interaction reference, ``task.reference_control``, from the same starts); goal: ``[trials, n, 4]``;
        energy: ``[steps + 1, trials]``; matching: ``[S, trials, n]``;
        energy_rate: ``[S, trials, 2]`` (dH/dt along what the robots execute and its scale,
        :func:`~lemurs.studies.metrics.policy_energy_rate`), at the samples of ``matching``
    """

    learned: Tensor
    expert: Tensor
    goal: Tensor
    energy: Tensor
    matching: Tensor
    collision_distance: float
    goal_tolerance: float
    goal_reference: str  # resolved: "robot" or "centroid"
    energy_tolerance: float
    energy_rate: Tensor
    reference: Tensor

    @cached_property
    def diverged(self) -> Tensor:
        """Whether each learned rollout left the finite numbers, ``[trials]`` bool."""
        return ~torch.isfinite(self.learned).all(dim=(0, 2, 3))

    def where_finite(self, values: Tensor) -> Tensor:
        """``values`` with NaN for the diverged trials (left out of the statistics)."""
        nan = torch.full((self.learned.shape[1],), float("nan"))
        return torch.where(self.diverged, nan, values.to(nan.dtype))

    @cached_property
    def tracking(self) -> Tensor:
        return self.where_finite(tracking_error(torch.nan_to_num(self.learned), self.expert))

    @cached_property
    def reference_tracking(self) -> Tensor:
        return tracking_error(self.reference, self.expert)

    def interaction_ratio(self) -> Tensor:
        return self.where_finite(interaction_ratio(torch.nan_to_num(self.learned), self.reference, self.expert))

    @cached_property
    def final_learned(self) -> tuple[Tensor, Tensor]:
        return final_goal_distance(self.learned, self.goal)

    @cached_property
    def final_expert(self) -> tuple[Tensor, Tensor]:
        return final_goal_distance(self.expert, self.goal)

    @cached_property
    def proximity_learned(self) -> tuple[Tensor, Tensor]:
        return proximity(self.learned, self.collision_distance)

    @cached_property
    def proximity_expert(self) -> tuple[Tensor, Tensor]:
        return proximity(self.expert, self.collision_distance)

    def reached(self, trajectory: Tensor) -> Tensor:
        return goal_reached(trajectory, self.goal, self.goal_tolerance, self.goal_reference).double()

    def energy_ratio(self) -> Tensor:
        with torch.no_grad():
            start = self.energy[0]
            return torch.where(start > 0, self.energy[-1] / start, torch.full_like(start, float("nan")))


@dataclass(frozen=True)
class Metric:
    """One per-trial metric: ``compute(rollouts) -> [trials]``; ``column``: its header in
    ``evaluation.md`` (``None``: not in the table) with cell format ``kind``;
    ``aggregated``: averaged over seeds by the scalability study."""

    name: str
    definition: str
    compute: Callable[[TeamRollouts], Tensor]
    column: str | None = None
    kind: str = "float"
    aggregated: bool = False

    def __post_init__(self) -> None:
        if self.kind not in CELL_KINDS:
            raise ValueError(f"metric {self.name!r}: cell kind must be one of {', '.join(CELL_KINDS)}, got {self.kind!r}")


def _residual(r: TeamRollouts) -> Tensor:
    return r.where_finite(r.matching.mean(dim=(0, 2)))


#: Every per-trial metric of a team size, in report and table order.
METRIC_TABLE: list[Metric] = [
    Metric(
        "interaction_ratio",
        "tracking_error / reference_tracking_error: 1 follows the expert no better than robots that ignore "
        "each other (the task's no-interaction reference), 0 is perfect imitation",
        lambda r: r.interaction_ratio(),
        "interaction ratio",
        aggregated=True,
    ),
    Metric(
        "tracking_error",
        "mean over the samples after the start and over the robots of ‖p_i(t) − p_i^expert(t)‖, learned rollout [m]",
        lambda r: r.tracking,
        "tracking error [m]",
        aggregated=True,
    ),
    Metric(
        "reference_tracking_error",
        "the same for the no-interaction reference (the expert without its interaction terms) [m]",
        lambda r: r.reference_tracking,
        "reference tracking [m]",
        aggregated=True,
    ),
    Metric(
        "loss_per_robot",
        "test loss / n: (1/K) Σ_{r=1..K} Σ_i ‖x_i(rT) − x̄_i(rT)‖² / n, learned vs expert (method §4)",
        lambda r: r.where_finite(trajectory_loss(r.learned, r.expert, per_robot=True)),
        aggregated=True,
    ),
    Metric(
        "final_distance_learned",
        "mean over robots of ‖p_i(K) − p̄_i‖, learned rollout [m]",
        lambda r: r.where_finite(r.final_learned[0]),
        "final dist. [m]",
        aggregated=True,
    ),
    Metric(
        "final_distance_expert",
        "mean over robots of ‖p_i(K) − p̄_i‖, expert rollout [m]",
        lambda r: r.final_expert[0],
        "final dist. expert [m]",
        aggregated=True,
    ),
    Metric(
        "final_distance_max_learned",
        "max over robots of ‖p_i(K) − p̄_i‖, learned rollout [m]",
        lambda r: r.where_finite(r.final_learned[1]),
    ),
    Metric(
        "final_distance_max_expert",
        "max over robots of ‖p_i(K) − p̄_i‖, expert rollout [m]",
        lambda r: r.final_expert[1],
    ),
    Metric(
        "goal_reached_learned",
        "1 if the learned rollout ends at its goal (see goal_reference and goal_tolerance_m), else 0",
        lambda r: r.reached(r.learned),
        "goal reached",
        "percent",
        aggregated=True,
    ),
    Metric(
        "goal_reached_expert",
        "1 if the expert rollout ends at its goal, else 0",
        lambda r: r.reached(r.expert),
        kind="percent",
    ),
    Metric(
        "min_distance_learned",
        "minimum distance between two robots over the learned rollout [m]",
        lambda r: r.where_finite(r.proximity_learned[0]),
        aggregated=True,
    ),
    Metric(
        "min_distance_expert",
        "minimum distance between two robots over the expert rollout [m]",
        lambda r: r.proximity_expert[0],
    ),
    Metric(
        "close_pairs",
        "distinct robot pairs closer than collision_distance_m at least once, learned rollout",
        lambda r: r.where_finite(r.proximity_learned[1]),
        "close pairs",
        "count",
        aggregated=True,
    ),
    Metric(
        "expert_close_pairs",
        "distinct robot pairs closer than collision_distance_m at least once, expert rollout",
        lambda r: r.proximity_expert[1].double(),
        "expert close pairs",
        "count",
        aggregated=True,
    ),
    Metric(
        "energy_nonincreasing",
        "fraction of steps with H_θ(t+1) ≤ H_θ(t) (relative tolerance energy_tolerance), learned rollout",
        lambda r: r.where_finite(energy_nonincreasing_fraction(r.energy, r.energy_tolerance)),
        "H non-increasing",
        "percent",
        aggregated=True,
    ),
    Metric(
        "energy_rate_nonpositive",
        "fraction of every 5th sample (and the last) with dH_θ/dt = ∇H_θ · [v, u] ≤ 0 in continuous time "
        "(relative tolerance energy_tolerance of Σ_i |∂H_θ/∂x_i · ẋ_i|), learned rollout",
        lambda r: r.where_finite(energy_rate_nonpositive_fraction(r.energy_rate, r.energy_tolerance)),
        kind="percent",
        aggregated=True,
    ),
    Metric(
        "energy_final_ratio",
        "H_θ(x(K)) / H_θ(x(0)), learned rollout",
        lambda r: r.where_finite(r.energy_ratio()),
    ),
    Metric(
        "matching_residual",
        "mean over robots and every 5th sample (and the last) of ‖[(J − R)∇H]_p − v‖, learned rollout [m/s]",
        _residual,
    ),
    Metric(
        "diverged",
        "1 if the learned rollout left the finite numbers, else 0 (such trials are left out of the other statistics)",
        lambda r: r.diverged.double(),
        "diverged",
        "diverged",
    ),
]


def per_trial(rollouts: TeamRollouts) -> dict[str, Tensor]:
    """Every metric of the table for one team size, ``{name: [trials]}`` in table order."""
    return {metric.name: metric.compute(rollouts) for metric in METRIC_TABLE}


def definitions() -> dict[str, str]:
    """``{name: definition}`` of every metric (the report's ``definitions``)."""
    return {metric.name: metric.definition for metric in METRIC_TABLE}


def table_columns() -> tuple[tuple[str, str, str], ...]:
    """The columns of ``evaluation.md``: ``(header, metric, kind)``."""
    return tuple((metric.column, metric.name, metric.kind) for metric in METRIC_TABLE if metric.column is not None)


def aggregated_metrics() -> tuple[str, ...]:
    """The metrics the scalability study averages over seeds."""
    return tuple(metric.name for metric in METRIC_TABLE if metric.aggregated)


__all__ = ["CELL_KINDS", "METRIC_TABLE", "Metric", "TeamRollouts", "aggregated_metrics", "definitions", "per_trial", "table_columns"]
