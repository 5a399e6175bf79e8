"""A miniature of the paper study (comparison + scalability), end to end.

Marked slow (excluded by default; run with ``pytest -m slow``): it trains a handful of tiny
runs through the real ``lemurs sweep`` → ``lemurs fit`` → ``lemurs compare`` and
``lemurs evaluate --scalability`` pipeline that produces ``docs/results.md``.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from lemurs.studies.compare import compare
from lemurs.studies.scalability import scalability
from lemurs.studies.sweep import run_sweep

pytestmark = pytest.mark.slow


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))

TINY = {
    "trainer.max_steps": 3,
    "trainer.val_check_interval": 3,
    "trainer.enable_progress_bar": False,
    "data.trajectories": 4,
    "data.samples": 20,
    "data.batch_size": 8,
    "data.eval_windows": 8,
    "checkpoint_every": 3,
}


def test_miniature_study_end_to_end(tmp_path, monkeypatch):
    monkeypatch.setenv("LEMURS_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.setenv("WANDB_MODE", "offline")
    comparison = {
        "name": "mini_comparison",
        "configs": ["configs/base.yaml"],
        "grid": {"task": ["time_varying_swapping"], "backbone": ["self_attention", "mlp"], "seed": [0, 1]},
        "overrides": TINY,
        "jobs": 2,
    }
    result = run_sweep(comparison, sweep_dir=tmp_path / "comparison", progress=False)
    index = json.loads((tmp_path / "comparison" / "index.json").read_text())
    assert [run["status"] for run in index["runs"]] == ["completed"] * 4, result
    tables = compare(tmp_path / "comparison")
    out = tmp_path / "comparison" / "compare"
    for name in ("curves.png", "comparison.md", "groups.csv", "runs.csv"):
        assert (out / name).is_file(), name
    # one group per backbone over both seeds; best loss = mean over seeds of each run's lowest logged val_loss
    groups = {row["backbone"]: row for row in read_csv(out / "groups.csv")}
    assert set(groups) == {"self_attention", "mlp"}
    for backbone, group in groups.items():
        assert (group["task"], group["runs"], group["seeds"]) == ("time_varying_swapping", "2", "0 1")
        lowest = [
            min(float(row["val_loss"]) for row in read_csv(Path(run["run_dir"]) / "metrics.csv") if row.get("val_loss"))
            for run in index["runs"] if run["backbone"] == backbone
        ]
        assert float(group["best_val_loss_mean"]) == pytest.approx(sum(lowest) / 2, rel=1e-6)
    assert (groups["self_attention"]["parameters"], groups["mlp"]["parameters"]) == ("2208", "4448")
    assert [row["name"] for row in tables["runs"]] == [run["name"] for run in index["runs"]]

    study = {
        "name": "mini_scalability",
        "configs": ["configs/base.yaml"],
        "grid": {
            "task": ["fixed_swapping"],
            "backbone": ["self_attention"],
            "seed": [0],
            "overrides": {"data.robots": [4, 8]},
        },
        "overrides": TINY,
        "jobs": 2,
    }
    run_sweep(study, sweep_dir=tmp_path / "scalability", progress=False)
    report = scalability(tmp_path / "scalability", robots=[4, 8, 16], trials=2, horizon=0.4, progress=False)
    # every run (trained at n = 4 and n = 8) evaluated at every requested size, none missing
    rows = {(row["train_robots"], row["robots"]): row for row in report["rows"]}
    assert set(rows) == {(train, robots) for train in (4, 8) for robots in (4, 8, 16)}
    assert all(row["runs"] == 1 and math.isfinite(row["loss_per_robot_mean"]) and row["loss_per_robot_mean"] > 0 for row in rows.values())
    assert report["missing"] == {}
    written = {path.name for path in (tmp_path / "scalability").rglob("*") if path.is_file()}
    assert any(name.endswith(".png") for name in written)
    assert any(name.endswith(".csv") for name in written)
