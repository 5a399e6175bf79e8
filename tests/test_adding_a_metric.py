"""``docs/adding-a-metric.md`` runs as written: the metric it adds to the one table appears in
the evaluation report (JSON and markdown) and in the scalability study, with the values of an
independent, loop-by-loop computation of the same path lengths."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

import lemurs
from guides import blocks
from lemurs.studies import metric_table, scalability
from lemurs.studies.evaluate import evaluate, evaluate_team_size

GUIDE = "adding-a-metric.md"
NAME = "path_length_learned"


@pytest.fixture
def added(monkeypatch):
    """The guide's Python block run against a copy of the table (the real one is left as it is)."""
    original = list(metric_table.METRIC_TABLE)
    monkeypatch.setattr(metric_table, "METRIC_TABLE", list(original))
    namespace: dict = {}
    (code,) = blocks(GUIDE, "python")
    exec(compile(code, f"{GUIDE} (python block)", "exec"), namespace)
    assert [metric.name for metric in metric_table.METRIC_TABLE] == [m.name for m in original] + [NAME]
    yield metric_table.METRIC_TABLE[-1]


def hand_path_lengths(learned: torch.Tensor) -> list[float]:
    """Per trial: the mean over robots of the summed step lengths, one step at a time."""
    steps, trials, robots = learned.shape[0] - 1, learned.shape[1], learned.shape[2]
    lengths = []
    for trial in range(trials):
        total = 0.0
        for robot in range(robots):
            for k in range(steps):
                dx = float(learned[k + 1, trial, robot, 0] - learned[k, trial, robot, 0])
                dy = float(learned[k + 1, trial, robot, 1] - learned[k, trial, robot, 1])
                total += math.hypot(dx, dy)
        lengths.append(total / robots)
    return lengths


def test_the_guide_names_the_parts_it_explains() -> None:
    text = (Path(__file__).resolve().parents[1] / "docs" / GUIDE).read_text()
    for mention in ("METRIC_TABLE", "lemurs/studies/metric_table.py", "TeamRollouts", "where_finite", "aggregated", "--scalability"):
        assert mention in text


def test_the_added_metric_is_computed_for_every_trial(added) -> None:
    assert added.column == "path learned [m]" and added.aggregated
    torch.manual_seed(0)
    policy = lemurs.create_policy("self_attention", "fixed_swapping", robots=4).eval()
    evaluation = evaluate_team_size(policy, 4, trials=3, steps=6, seed=2)
    values = evaluation.record["trials"][NAME]
    assert values == pytest.approx(hand_path_lengths(evaluation.learned), rel=1e-5)
    assert all(value > 0 for value in values)


def test_the_added_metric_reaches_the_report_and_the_study(added, tmp_path) -> None:
    torch.manual_seed(0)
    policy = lemurs.create_policy("self_attention", "fixed_swapping", robots=4).eval()
    report = evaluate(policy, robots=[4], trials=2, horizon=0.2, out=tmp_path / "evaluation", progress=False)
    stored = json.loads((tmp_path / "evaluation" / "evaluation.json").read_text())
    assert stored["definitions"][NAME] == "mean over robots of the distance travelled along the learned rollout [m]"
    record = stored["team_sizes"][0]
    assert record["metrics"][NAME]["mean"] == pytest.approx(sum(record["trials"][NAME]) / 2)

    markdown = (tmp_path / "evaluation" / "evaluation.md").read_text()
    header = next(line for line in markdown.splitlines() if line.startswith("| n"))
    assert header.rstrip(" |").endswith("| path learned [m]")
    assert f"- path learned [m] (`{NAME}`): mean over robots" in markdown

    run = scalability._run_result({"name": "run", "seed": 0}, report, tmp_path)
    row = scalability.aggregate([run])[0]
    assert row[f"{NAME}_mean"] == pytest.approx(record["metrics"][NAME]["mean"]) and row[f"{NAME}_std"] == 0.0
    assert scalability.format_csv([row]).splitlines()[0].endswith(f"{NAME}_mean,{NAME}_std")
