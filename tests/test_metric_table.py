"""The one table of evaluation metrics (lemurs.studies.metric_table): the evaluation's definitions
and per-trial values, its markdown columns and the scalability aggregation all follow it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

import lemurs
from lemurs.studies import metric_table, scalability
from lemurs.studies.evaluate import evaluate, format_markdown
from lemurs.studies.metric_table import METRIC_TABLE, Metric

# What the reports and the tests of the study depend on, written out by hand.
NAMES = [
    "interaction_ratio", "tracking_error", "reference_tracking_error",
    "loss_per_robot", "final_distance_learned", "final_distance_expert", "final_distance_max_learned",
    "final_distance_max_expert", "goal_reached_learned", "goal_reached_expert", "min_distance_learned",
    "min_distance_expert", "close_pairs", "expert_close_pairs", "energy_nonincreasing",
    "energy_rate_nonpositive", "energy_final_ratio", "matching_residual", "diverged",
]  # fmt: skip
COLUMNS = [  # evaluation.md leads with the interaction ratio
    ("interaction ratio", "interaction_ratio", "float"),
    ("tracking error [m]", "tracking_error", "float"),
    ("reference tracking [m]", "reference_tracking_error", "float"),
    ("final dist. [m]", "final_distance_learned", "float"),
    ("final dist. expert [m]", "final_distance_expert", "float"),
    ("goal reached", "goal_reached_learned", "percent"),
    ("close pairs", "close_pairs", "count"),
    ("expert close pairs", "expert_close_pairs", "count"),
    ("H non-increasing", "energy_nonincreasing", "percent"),
    ("diverged", "diverged", "diverged"),
]
AGGREGATED = [
    "interaction_ratio", "tracking_error", "reference_tracking_error",
    "loss_per_robot", "final_distance_learned", "final_distance_expert", "goal_reached_learned",
    "min_distance_learned", "close_pairs", "expert_close_pairs", "energy_nonincreasing",
    "energy_rate_nonpositive",
]  # fmt: skip


def test_the_table_keeps_every_name_header_and_aggregated_metric() -> None:
    assert [metric.name for metric in METRIC_TABLE] == NAMES
    assert list(metric_table.table_columns()) == COLUMNS
    assert list(metric_table.aggregated_metrics()) == AGGREGATED
    assert list(metric_table.definitions()) == NAMES
    assert metric_table.definitions()["energy_final_ratio"] == "H_θ(x(K)) / H_θ(x(0)), learned rollout"


def test_percentages_keep_a_decimal() -> None:
    """98.6 % of the steps is not written as 99 % (a target read off the table)."""
    from lemurs.studies.evaluation_report import format_cell

    assert format_cell({"mean": 0.986, "std": 0.0, "count": 3, "total": 3}, "percent") == "98.6 %"


def test_the_markdown_defines_only_the_columns_it_shows(tmp_path) -> None:
    torch.manual_seed(0)
    policy = lemurs.create_policy("self_attention", "fixed_swapping", robots=4).eval()
    report = evaluate(policy, robots=[4], trials=1, horizon=0.2, out=tmp_path / "evaluation", progress=False)
    definitions = format_markdown(report).split("## Definitions")[1]
    assert "`interaction_ratio`" in definitions and "`matching_residual`" not in definitions


def test_an_unknown_cell_kind_is_refused() -> None:
    with pytest.raises(ValueError, match="cell kind must be one of float, percent, count, diverged"):
        Metric("x", "y", lambda r: r.diverged.double(), "x", kind="bar")


def test_a_metric_added_to_the_table_appears_in_the_report_the_markdown_and_the_study(tmp_path, monkeypatch) -> None:
    def robot_pairs(r: metric_table.TeamRollouts) -> torch.Tensor:
        trials, robots = r.goal.shape[:2]
        return torch.full((trials,), robots * (robots - 1) / 2)

    added = Metric("robot_pairs", "unordered robot pairs of the team", robot_pairs, "pairs", aggregated=True)
    hidden = Metric("constant_seven", "seven", lambda r: torch.full((r.learned.shape[1],), 7.0))
    monkeypatch.setattr(metric_table, "METRIC_TABLE", [*METRIC_TABLE, added, hidden])

    torch.manual_seed(0)
    policy = lemurs.create_policy("self_attention", "fixed_swapping", robots=4).eval()
    report = evaluate(policy, robots=[4], trials=2, horizon=0.2, out=tmp_path / "evaluation", progress=False)
    record = report["team_sizes"][0]
    assert report["definitions"]["robot_pairs"] == "unordered robot pairs of the team"
    assert list(report["definitions"]) == NAMES + ["robot_pairs", "constant_seven"]
    assert record["trials"]["robot_pairs"] == [6.0, 6.0]  # 4 robots: 4 · 3 / 2 pairs
    assert list(record["metrics"]) == NAMES + ["robot_pairs", "constant_seven"]
    assert record["metrics"]["constant_seven"]["mean"] == 7.0
    stored = json.loads((tmp_path / "evaluation" / "evaluation.json").read_text())
    assert stored["definitions"] == report["definitions"]

    markdown = (tmp_path / "evaluation" / "evaluation.md").read_text()
    header = next(line for line in markdown.splitlines() if line.startswith("| n"))
    assert header.rstrip(" |").endswith("diverged | pairs")  # after the table's last column
    assert "seven" not in header
    row_of_n4 = next(line for line in markdown.splitlines() if line.startswith("| 4"))
    assert row_of_n4.rstrip(" |").endswith("| 6 ± 0")
    assert format_markdown(report) == markdown

    run = scalability._run_result({"name": "r", "seed": 0}, report, Path(tmp_path))
    assert run["team_sizes"]["4"]["robot_pairs"] == 6.0
    assert "constant_seven" not in run["team_sizes"]["4"]
    row = scalability.aggregate([run])[0]
    assert row["robot_pairs_mean"] == 6.0 and row["robot_pairs_std"] == 0.0
    assert "constant_seven_mean" not in row
    assert scalability.format_csv([row]).splitlines()[0].endswith("robot_pairs_mean,robot_pairs_std")
