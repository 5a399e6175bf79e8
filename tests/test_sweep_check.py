"""``lemurs sweep``: every run's options are checked as ``lemurs fit`` will, in a dry run too."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from lemurs.studies.sweep import SweepSpecError, main, run_sweep

REPOSITORY = Path(__file__).resolve().parents[1]


def spec_file(tmp_path: Path, **overrides) -> Path:
    spec = {
        "name": "check",
        "configs": [str(REPOSITORY / "configs" / "base.yaml")],
        "grid": {"task": ["fixed_swapping"], "backbone": ["self_attention", "mlp"], "seed": [0]},
        "overrides": {"trainer.max_steps": 3, **overrides},
    }
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def test_dry_run_rejects_a_misspelled_option_naming_it_and_the_valid_ones(tmp_path: Path) -> None:
    path = spec_file(tmp_path, **{"trainer.max_stepz": 3})
    with pytest.raises(SweepSpecError) as caught:
        run_sweep(path, dry_run=True, sweep_dir=tmp_path / "sweep")
    message = str(caught.value)
    assert "unknown option --trainer.max_stepz (did you mean --trainer.max_steps?)" in message
    assert "valid --trainer.* options:" in message and "--trainer.val_check_interval" in message
    assert "run fixed_swapping-self_attention-s0 (and 1 more runs)" in message
    assert not (tmp_path / "sweep").exists()


@pytest.mark.parametrize(
    "override, expected",
    [
        ({"model.j_form": "bogus"}, "--model.j_form: got 'bogus'"),
        ({"data.robots": 0}, "--data.robots:"),
        ({"data.batch_size": 0}, "batch_size must be a positive integer"),
    ],
)
def test_dry_run_rejects_values_that_every_run_would_fail_on(tmp_path: Path, capsys, override, expected) -> None:
    path = spec_file(tmp_path, **override)
    assert main([str(path), "--dry-run", "--sweep-dir", str(tmp_path / "sweep")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and expected in err, err


def test_a_valid_spec_still_plans_every_run(tmp_path: Path) -> None:
    result = run_sweep(spec_file(tmp_path), dry_run=True, sweep_dir=tmp_path / "sweep")
    assert [run["name"] for run in result.runs] == ["fixed_swapping-self_attention-s0", "fixed_swapping-mlp-s0"]


def test_a_real_sweep_whose_every_run_would_fail_is_refused_before_any_run(tmp_path: Path) -> None:
    path = spec_file(tmp_path, **{"trainer.max_stepz": 3})
    with pytest.raises(SweepSpecError, match=r"unknown option --trainer\.max_stepz"):
        run_sweep(path, sweep_dir=tmp_path / "sweep", progress=False)
    assert not list((tmp_path / "sweep").glob("runs/*"))  # nothing started


@pytest.mark.parametrize(
    "where",
    ["overrides", "grid.overrides", "runs"],
)
def test_the_cli_dry_run_rejects_a_misspelled_override_key_wherever_it_is(tmp_path: Path, capsys, where) -> None:
    spec = yaml.safe_load(spec_file(tmp_path).read_text())
    if where == "grid.overrides":
        spec["grid"]["overrides"] = {"model.backbone_optionz.hidden_features": [[8, 8]]}
    elif where == "runs":
        spec["runs"] = [{"task": "flocking", "backbone": "self_attention", "overrides": {"model.backbone_optionz.hidden_features": [8, 8]}}]
    else:
        spec["overrides"]["model.backbone_optionz.hidden_features"] = [8, 8]
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(spec))
    assert main([str(path), "--dry-run", "--sweep-dir", str(tmp_path / "sweep")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("lemurs sweep: error:")
    assert "unknown option --model.backbone_optionz.hidden_features" in err and "--model.backbone_options" in err
    assert not (tmp_path / "sweep").exists()
