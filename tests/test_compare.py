"""``lemurs compare``: curves, mean ± std tables and errors, on hand-made sweep directories
whose numbers are known (the real end-to-end sweep + compare is in test_sweep.py)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from lemurs.studies import compare as compare_module
from lemurs.studies.compare import CompareError, compare, read_curve

# (task, backbone, seed) -> validation losses logged at steps 10, 20, 30
CURVES = {
    ("fixed_swapping", "self_attention", 0): [1.0, 0.10, 0.20],
    ("fixed_swapping", "self_attention", 1): [2.0, 0.30, 0.25],
    ("fixed_swapping", "self_attention", 2): [3.0, 0.50, 0.60],
    ("fixed_swapping", "mlp", 0): [4.0, 2.0, 1.0],
    ("fixed_swapping", "mlp", 1): [5.0, 3.0, 2.0],
    ("flocking", "self_attention", 0): [0.4, 0.2, 0.1],
    ("flocking", "self_attention", 1): [0.5, 0.3, 0.2],
}
PARAMETERS = {"self_attention": 2208, "mlp": 4448}


def write_run(run_dir: Path, task: str, backbone: str, seed: int, losses: list[float], status: str = "completed", wall: float = 10.0) -> None:
    run_dir.mkdir(parents=True)
    with open(run_dir / "metrics.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["epoch", "step", "train_loss", "untrained_val_loss", "val_loss", "val_loss_per_robot"])
        writer.writerow(["", 0, "", 9.0, "", ""])  # the untrained policy, before step 1
        for number, loss in enumerate(losses, 1):
            step = 10 * number
            writer.writerow([0, step - 1, 2 * loss, "", "", ""])  # a training row
            writer.writerow([0, step, "", "", loss, loss / 4])
    summary = {
        "task": task, "backbone": backbone, "robots": 4, "seed": seed, "data_seed": 0,
        "parameters": PARAMETERS[backbone], "steps": 10 * len(losses), "best_val_loss": min(losses),
        "final_val_loss": losses[-1], "untrained_val_loss": 9.0, "wall_time_s": wall,
        "status": status, "error": None if status == "completed" else "diverged", "run_dir": str(run_dir),
    }  # fmt: skip
    (run_dir / "summary.json").write_text(json.dumps(summary))


def make_sweep(root: Path, curves: dict = CURVES, failed: dict | None = None, overrides: dict | None = None) -> Path:
    """A directory laid out as ``lemurs sweep`` leaves it: index.json + runs/NAME/."""
    entries = []
    for (task, backbone, seed), losses in {**curves, **(failed or {})}.items():
        axes = (overrides or {}).get((task, backbone, seed), {})
        name = f"{task}-{backbone}-s{seed}" + "".join(f"-{k.split('.')[-1]}{v}" for k, v in axes.items())
        status = "failed" if failed and (task, backbone, seed) in failed else "completed"
        write_run(root / "runs" / name, task, backbone, seed, losses, status=status, wall=10.0 + seed)
        entries.append(
            {"name": name, "task": task, "backbone": backbone, "seed": seed, "overrides": axes, "status": status,
             "run_dir": str(root / "runs" / name), "log": str(root / "runs" / f"{name}.log"), "metrics": {}}
        )  # fmt: skip
    (root / "index.json").write_text(json.dumps({"name": "hand_made", "runs": entries}))
    return root


def rows(path: Path) -> list[dict]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def test_groups_hold_mean_and_sample_std_over_seeds(tmp_path):
    sweep = make_sweep(tmp_path / "sweep")
    result = compare(sweep)
    groups = {(r["task"], r["backbone"]): r for r in rows(result["groups_csv"])}
    assert list(groups) == [("fixed_swapping", "self_attention"), ("fixed_swapping", "mlp"), ("flocking", "self_attention")]
    attention = groups["fixed_swapping", "self_attention"]
    best = [0.10, 0.25, 0.50]  # the minimum of each seed's curve (the untrained 9.0 never counts)
    final = [0.20, 0.25, 0.60]
    assert attention["runs"] == "3" and attention["seeds"] == "0 1 2"
    assert float(attention["best_val_loss_mean"]) == pytest.approx(np.mean(best))
    assert float(attention["best_val_loss_std"]) == pytest.approx(np.std(best, ddof=1))
    assert float(attention["final_val_loss_mean"]) == pytest.approx(np.mean(final))
    assert float(attention["final_val_loss_std"]) == pytest.approx(np.std(final, ddof=1))
    assert attention["parameters"] == "2208" and attention["steps"] == "30"
    assert float(attention["wall_time_s_mean"]) == pytest.approx(11.0)  # 10 + seed
    mlp = groups["fixed_swapping", "mlp"]
    assert float(mlp["best_val_loss_mean"]) == pytest.approx(1.5) and float(mlp["best_val_loss_std"]) == pytest.approx(np.std([1.0, 2.0], ddof=1))
    assert mlp["parameters"] == "4448"

    runs = rows(result["runs_csv"])
    assert len(runs) == len(CURVES)
    first = runs[0]
    assert first["name"] == "fixed_swapping-self_attention-s0" and float(first["best_val_loss"]) == pytest.approx(0.10)
    assert float(first["final_val_loss"]) == pytest.approx(0.20) and float(first["untrained_val_loss"]) == 9.0

    markdown = result["markdown"].read_text()
    assert "# Sweep hand_made: val_loss" in markdown
    assert f"| fixed_swapping | self_attention | 3 | {np.mean(best):.4g} ± {np.std(best, ddof=1):.4g} |" in markdown
    assert "| fixed_swapping-mlp-s1 | fixed_swapping | mlp | 1 | completed |" in markdown
    assert markdown.count("\n| ") == 2 + 3 + len(CURVES)  # two header rows, 3 groups, the runs


def test_the_figure_has_one_panel_per_task(tmp_path):
    import matplotlib.image

    result = compare(make_sweep(tmp_path / "sweep"), out=tmp_path / "out")
    assert result["figure"] == tmp_path / "out" / "curves.png"
    image = matplotlib.image.imread(result["figure"])
    assert image.shape[1] == 2 * 5 * 120  # 2 tasks side by side, 5 inches each at 120 dpi
    assert 4 * 120 <= image.shape[0] <= 5 * 120  # one legend row below the panels
    assert image.std() > 0.05  # not blank


def test_curves_start_at_the_untrained_loss_and_keep_the_last_value_of_a_repeated_step(tmp_path):
    path = tmp_path / "metrics.csv"
    path.write_text("epoch,step,train_loss,untrained_val_loss,val_loss\n,0,,5.0,\n0,10,,,1.0\n0,20,,,0.5\n0,20,,,0.4\n0,30,0.3,,\n")
    steps, values = read_curve(path)
    assert steps.tolist() == [0, 10, 20] and values.tolist() == [5.0, 1.0, 0.4]
    steps, values = read_curve(path, include_untrained=False)
    assert steps.tolist() == [10, 20]
    steps, values = read_curve(path, "train_loss")
    assert steps.tolist() == [30] and values.tolist() == [0.3]


def test_failed_runs_are_listed_but_not_aggregated_unless_asked(tmp_path):
    failed = {("fixed_swapping", "mlp", 2): [6.0, 0.001, float("nan")]}
    sweep = make_sweep(tmp_path / "sweep", failed=failed)
    result = compare(sweep)
    mlp = next(g for g in result["groups"] if g["backbone"] == "mlp")
    assert mlp["runs"] == 2 and mlp["best_val_loss_mean"] == pytest.approx(1.5)
    statuses = {r["name"]: r["status"] for r in result["runs"]}
    assert statuses["fixed_swapping-mlp-s2"] == "failed"
    included = compare(sweep, out=tmp_path / "all", include_failed=True)
    mlp = next(g for g in included["groups"] if g["backbone"] == "mlp")
    assert mlp["runs"] == 3 and mlp["best_val_loss_mean"] == pytest.approx((1.0 + 2.0 + 0.001) / 3)


def test_override_variants_are_separate_groups(tmp_path):
    curves = {("fixed_swapping", "self_attention", s): [1.0, 0.5 + s] for s in (0, 1)}
    curves.update({("fixed_swapping", "self_attention", s + 10): [1.0, 0.1 * (s + 1)] for s in (0, 1)})
    overrides = {("fixed_swapping", "self_attention", s): {"model.j_form": "gyrator"} for s in (0, 1)}
    overrides.update({("fixed_swapping", "self_attention", s + 10): {"model.j_form": "general"} for s in (0, 1)})
    result = compare(make_sweep(tmp_path / "sweep", curves=curves, overrides=overrides))
    variants = {g["variant"]: g for g in result["groups"]}
    assert set(variants) == {"j_form=gyrator", "j_form=general"}
    assert variants["j_form=general"]["best_val_loss_mean"] == pytest.approx(0.15)
    assert "| fixed_swapping | self_attention | j_form=general | 2 |" in result["markdown"].read_text()


def test_another_metric_column(tmp_path):
    result = compare(make_sweep(tmp_path / "sweep"), metric="val_loss_per_robot")
    attention = result["groups"][0]
    assert attention["best_val_loss_per_robot_mean"] == pytest.approx(np.mean([0.10, 0.25, 0.50]) / 4)
    assert (tmp_path / "sweep" / "compare" / "curves.png").is_file()


def test_run_directories_without_an_index(tmp_path):
    root = tmp_path / "runs"
    write_run(root / "fixed_swapping-self_attention-s0", "fixed_swapping", "self_attention", 0, [1.0, 0.5])
    write_run(root / "fixed_swapping-self_attention-s1", "fixed_swapping", "self_attention", 1, [1.0, 0.3])
    result = compare(root)
    (group,) = result["groups"]
    assert group["runs"] == 2 and group["best_val_loss_mean"] == pytest.approx(0.4)


def test_errors_name_the_problem(tmp_path, capsys):
    with pytest.raises(CompareError, match="does not exist"):
        compare(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CompareError, match="no index.json and no run directories with metrics.csv"):
        compare(tmp_path / "empty")
    sweep = make_sweep(tmp_path / "sweep")
    with pytest.raises(CompareError, match=r"no run .* logged 'val_acc'; metrics.csv columns: train_loss, untrained_val_loss, val_loss"):
        compare(sweep, metric="val_acc")
    failed_only = make_sweep(tmp_path / "failed", curves={}, failed={("flocking", "mlp", 0): [1.0]})
    with pytest.raises(CompareError, match=r"no completed runs .* \(1 runs: failed\); finish the sweep first or pass --include-failed"):
        compare(failed_only)
    assert compare_module.main([str(sweep), "--metric", "val_acc"]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("lemurs compare: error:") and "\n" not in error
    assert not (sweep / "compare").exists()  # nothing written on error


def test_cli_writes_the_files_and_prints_the_table(tmp_path, capsys):
    sweep = make_sweep(tmp_path / "sweep")
    assert compare_module.main([str(sweep), "--out", str(tmp_path / "out")]) == 0
    printed = capsys.readouterr().out
    assert "## Per task and backbone" in printed and "curves.png" in printed
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["comparison.md", "curves.png", "groups.csv", "runs.csv"]


def test_tuned_runs_show_both_policies_closed_loop_distances(tmp_path):
    sweep = make_sweep(tmp_path / "sweep")
    hand = {0: (0.06, 0.015), 1: (0.05, 0.023), 2: (0.04, 0.019)}  # seed -> (best.ckpt, tuned.ckpt) [m]
    for seed, (imitation, tuned) in hand.items():
        path = sweep / "runs" / f"fixed_swapping-self_attention-s{seed}" / "summary.json"
        summary = json.loads(path.read_text())
        summary["tuning"] = {"imitation_final_distance": imitation, "tuned_final_distance": tuned}
        path.write_text(json.dumps(summary))
    result = compare(sweep)
    groups = {(r["task"], r["backbone"]): r for r in rows(result["groups_csv"])}
    attention = groups["fixed_swapping", "self_attention"]
    assert float(attention["tuned_final_distance_mean"]) == pytest.approx((0.015 + 0.023 + 0.019) / 3)
    assert float(attention["imitation_final_distance_std"]) == pytest.approx(0.01)
    assert groups["fixed_swapping", "mlp"]["tuned_final_distance_mean"] == ""  # not tuned: an empty cell
    markdown = result["markdown"].read_text()
    assert "| tuned.ckpt closed-loop final distance (m) |" in markdown
    assert "| 0.06 | 0.015 |" in markdown  # seed 0's row ends with both distances
    # a sweep without tuned runs keeps its tables as they were
    plain = compare(make_sweep(tmp_path / "plain"))
    assert "closed-loop final distance" not in plain["markdown"].read_text()


def test_runs_evaluated_in_closed_loop_bring_their_interaction_ratio(tmp_path):
    """A run's evaluation/evaluation.json adds its measures per team size; the group holds the
    mean and sample std over seeds (seeds 0, 1 of self_attention: 0.4 and 0.6 at n = 12)."""
    sweep = make_sweep(tmp_path / "sweep")
    for seed, ratio in ((0, 0.4), (1, 0.6)):
        evaluation = sweep / "runs" / f"fixed_swapping-self_attention-s{seed}" / "evaluation"
        evaluation.mkdir()
        entry = {"robots": 12, "status": "evaluated", "metrics": {
            "interaction_ratio": {"mean": ratio}, "tracking_error": {"mean": ratio / 2},
            "reference_tracking_error": {"mean": 0.5}, "close_pairs": {"mean": 1.0}, "expert_close_pairs": {"mean": 2.0}}}
        (evaluation / "evaluation.json").write_text(json.dumps({"team_sizes": [entry, {"robots": 5, "status": "skipped"}]}))
    result = compare(sweep)
    groups = {(r["task"], r["backbone"]): r for r in rows(result["groups_csv"])}
    attention = groups["fixed_swapping", "self_attention"]
    assert float(attention["interaction_ratio_n12_mean"]) == pytest.approx(0.5)
    assert float(attention["interaction_ratio_n12_std"]) == pytest.approx(np.std([0.4, 0.6], ddof=1))
    runs = {r["name"]: r for r in rows(result["runs_csv"])}
    assert float(runs["fixed_swapping-self_attention-s0"]["expert_close_pairs_n12"]) == 2.0
    assert "interaction ratio n = 12" in result["markdown"].read_text()
    assert "interaction_ratio_n5" not in attention  # a skipped size brings nothing
