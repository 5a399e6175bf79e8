"""``lemurs cache list | clear`` and the cache lines of ``lemurs generate`` and ``lemurs fit``."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from lemurs import cli
from lemurs.data.cache import format_size
from lemurs.data import generate_dataset, generate_main
from lemurs.training import DemonstrationDataModule

SMALL = {"trajectories": 3, "samples": 12, "progress": False}


def bytes_under(path: Path) -> int:
    return sum(os.path.getsize(os.path.join(d, f)) for d, _, files in os.walk(path) for f in files)


@pytest.fixture()
def cache(tmp_path: Path) -> Path:
    root = tmp_path / "cache"
    generate_dataset("fixed_swapping", robots=4, cache_dir=root, **SMALL)
    generate_dataset("fixed_swapping", robots=6, cache_dir=root, **SMALL)
    generate_dataset("flocking", robots=4, cache_dir=root, **SMALL)
    (root / "notes.txt").write_text("mine")  # not a dataset: never touched
    (root / "keep-me").mkdir()
    return root


def entry_names(root: Path) -> list[str]:
    return sorted(p.name for p in root.iterdir() if p.is_dir() and p.name != "keep-me")


def test_list_shows_every_dataset_with_its_size_and_the_total(cache: Path, capsys) -> None:
    assert cli.main(["cache", "list", "--dir", str(cache)]) == 0
    out = capsys.readouterr().out
    lines = out.strip().splitlines()
    assert len(lines) == 4
    for name in entry_names(cache):
        size = format_size(bytes_under(cache / name))
        line = next(line for line in lines if name.split("-")[0] in line and f"n={name.split('-n')[1].split('-')[0]} " in line)
        assert line.strip().startswith(size)
    total = sum(bytes_under(cache / name) for name in entry_names(cache))
    assert lines[-1] == f"{cache}: 3 dataset folders, {format_size(total)}"


def test_list_orders_team_sizes_as_numbers(tmp_path: Path, capsys) -> None:
    root = tmp_path / "cache"
    for robots in (16, 4, 8):
        generate_dataset("fixed_swapping", robots=robots, cache_dir=root, **SMALL)
    assert cli.main(["cache", "list", "--dir", str(root)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()[:-1]
    assert [line.split("n=")[1].split()[0] for line in lines] == ["4", "8", "16"]


def test_clear_everything_needs_yes_and_keeps_other_files(cache: Path, capsys) -> None:
    before = entry_names(cache)
    assert cli.main(["cache", "clear", "--dir", str(cache)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--yes" in err and "3 dataset folders" in err
    assert entry_names(cache) == before
    assert cli.main(["cache", "clear", "--dir", str(cache), "--yes"]) == 0
    assert entry_names(cache) == []
    assert (cache / "notes.txt").read_text() == "mine" and (cache / "keep-me").is_dir()


def test_clear_by_task_and_robots_removes_only_those(cache: Path, capsys) -> None:
    assert cli.main(["cache", "clear", "--dir", str(cache), "--task", "fixed_swapping", "--robots", "6"]) == 0
    assert [n.split("-")[0] + "-" + n.split("-")[1] for n in entry_names(cache)] == ["fixed_swapping-n4", "flocking-n4"]
    assert "removed 1 dataset folder" in capsys.readouterr().out
    assert cli.main(["cache", "clear", "--dir", str(cache), "--task", "flocking"]) == 0
    assert [n.split("-")[0] for n in entry_names(cache)] == ["fixed_swapping"]
    assert cli.main(["cache", "clear", "--dir", str(cache), "--task", "flockin"]) == 2
    assert "valid tasks" in capsys.readouterr().err


def test_generate_and_fit_say_where_and_how_much_they_cache(tmp_path: Path, capsys) -> None:
    root = tmp_path / "cache"
    assert generate_main(["--task", "fixed_swapping", "--trajectories", "3", "--samples", "12", "--quiet", "--out", str(root)]) == 0
    out = capsys.readouterr().out
    (entry,) = entry_names(root)
    assert f"dataset cache: {root / entry} ({format_size(bytes_under(root / entry))}); {root} holds 1 dataset" in out
    module = DemonstrationDataModule(task="flocking", trajectories=3, samples=12, eval_windows=2, batch_size=2, cache_dir=str(root))
    module.prepare_data()
    err = capsys.readouterr().err
    total = format_size(bytes_under(root))
    assert "dataset cache: " in err and f"{root} holds 2 datasets, {total}" in err
