"""A miniature of the paper study (comparison + scalability), end to end.

Marked slow (excluded by default; run with ``pytest -m slow``): it trains a handful of tiny
runs through the real ``lemurs sweep`` → ``lemurs fit`` → ``lemurs compare`` and
``lemurs evaluate --scalability`` pipeline that produces ``docs/results.md``.
"""

from __future__ import annotations

import json

import pytest

from lemurs.compare import compare
from lemurs.scalability import scalability
from lemurs.sweep import run_sweep

pytestmark = pytest.mark.slow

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
    assert "self_attention" in (out / "comparison.md").read_text() and tables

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
    assert report
    written = {path.name for path in (tmp_path / "scalability").rglob("*") if path.is_file()}
    assert any(name.endswith(".png") for name in written)
    assert any(name.endswith(".csv") for name in written)
