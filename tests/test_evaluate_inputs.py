"""``lemurs evaluate`` inputs: run directories, team sizes checked first, earlier evaluations kept."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
import torch

import lemurs
from lemurs.checkpoints import save_policy
from lemurs.studies.evaluate_cli import main

FAST = ["--trials", "1", "--horizon", "0.2", "--no-progress"]


def saved(path: Path, backbone: str = "self_attention") -> Path:
    torch.manual_seed(0)
    return save_policy(lemurs.create_policy(backbone, "fixed_swapping", robots=4), path)


def files_of(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.rglob("*") if p.is_file()}


@pytest.fixture()
def run_dir(tmp_path: Path) -> Path:
    saved(tmp_path / "quickstart" / "checkpoints" / "best.ckpt")
    return tmp_path / "quickstart"


def test_a_second_evaluation_goes_to_a_new_folder(run_dir: Path, capsys) -> None:
    checkpoint = run_dir / "checkpoints" / "best.ckpt"
    assert main([str(checkpoint), "--robots", "4", *FAST]) == 0
    first = files_of(run_dir / "evaluation")
    assert json.loads((run_dir / "evaluation" / "evaluation.json").read_text())["settings"]["robots"] == [4]
    assert main([str(checkpoint), "--robots", "4", "6", *FAST]) == 0
    assert files_of(run_dir / "evaluation") == first  # the earlier evaluation is untouched
    second = json.loads((run_dir / "evaluation-2" / "evaluation.json").read_text())
    assert second["settings"]["robots"] == [4, 6] and second["out"] == str(run_dir / "evaluation-2")
    assert "evaluation-2" in capsys.readouterr().out


def test_an_out_folder_with_an_evaluation_is_refused_unless_overwrite(run_dir: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "eval"
    assert main([str(run_dir), "--robots", "4", "--out", str(out), *FAST]) == 0
    before = files_of(out)
    capsys.readouterr()
    assert main([str(run_dir), "--robots", "6", "--out", str(out), *FAST]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "already holds an evaluation" in err and "--overwrite" in err
    assert files_of(out) == before
    assert main([str(run_dir), "--robots", "6", "--out", str(out), "--overwrite", *FAST]) == 0
    assert json.loads((out / "evaluation.json").read_text())["settings"]["robots"] == [6]


def test_a_run_directory_means_its_best_checkpoint(run_dir: Path, tmp_path: Path) -> None:
    assert main([str(run_dir), "--robots", "4", *FAST]) == 0
    report = json.loads((run_dir / "evaluation" / "evaluation.json").read_text())
    assert Path(report["checkpoint"]) == run_dir / "checkpoints" / "best.ckpt"
    (tmp_path / "empty").mkdir()
    assert main([str(tmp_path / "empty"), *FAST]) == 2


def test_an_unsupported_team_size_is_one_line_before_any_work(run_dir: Path, capsys) -> None:
    assert main([str(run_dir), "--robots", "4", "3", "--plots", *FAST]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "--robots 3" in lines[0] and "even" in lines[0]
    assert not (run_dir / "evaluation").exists()  # nothing written
    assert main([str(run_dir), "--robots", "4", "--plots", "--plot-robots", "5", *FAST]) == 2
    assert "--plot-robots 5" in capsys.readouterr().err


def test_a_fixed_size_backbone_asked_for_another_size_names_its_size(tmp_path: Path, capsys) -> None:
    checkpoint = saved(tmp_path / "mlp" / "checkpoints" / "best.ckpt", backbone="mlp")
    assert main([str(checkpoint), "--robots", "8", *FAST]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--robots 8" in err and "built for teams of 4 robots" in err
    assert not (tmp_path / "mlp" / "evaluation").exists()
    assert main([str(checkpoint), *FAST]) == 0  # its own size by default
    report = json.loads((tmp_path / "mlp" / "evaluation" / "evaluation.json").read_text())
    assert report["settings"]["robots"] == [4] and not report["missing"]


def test_help_says_how_earlier_evaluations_are_kept() -> None:
    from lemurs.studies.evaluate_cli import build_parser

    text = " ".join(build_parser().format_help().split())
    assert "never overwrites an earlier one" in text and "evaluation-2" in text and "--overwrite" in text
    assert "or a run directory" in text
