"""The one atomic write (lemurs.files) and the one finite_or_none."""

from __future__ import annotations

import json
import math
import re

import pytest
import torch

from lemurs import files
from lemurs.files import atomic_open, atomic_torch_save, atomic_write_bytes, atomic_write_text, atomic_write_with


def test_atomic_write_text_writes_the_text_and_leaves_no_temporary_file(tmp_path) -> None:
    target = tmp_path / "sub" / "report.json"  # the folder is created
    atomic_write_text(target, "first\r\nline ü\n")
    assert target.read_bytes() == "first\r\nline ü\n".encode("utf-8")  # written exactly as given
    atomic_write_text(target, "second\n")
    assert target.read_text() == "second\n"
    assert sorted(path.name for path in target.parent.iterdir()) == ["report.json"]


def test_atomic_write_bytes_and_torch_save(tmp_path) -> None:
    atomic_write_bytes(tmp_path / "blob.bin", b"\x00\x01\x02")
    assert (tmp_path / "blob.bin").read_bytes() == b"\x00\x01\x02"
    atomic_torch_save({"weight": torch.arange(3)}, tmp_path / "model.pt")
    assert torch.equal(torch.load(tmp_path / "model.pt", weights_only=True)["weight"], torch.tensor([0, 1, 2]))
    assert sorted(path.name for path in tmp_path.iterdir()) == ["blob.bin", "model.pt"]


def test_a_failing_serialisation_leaves_the_previous_file_intact(tmp_path) -> None:
    target = tmp_path / "summary.json"
    atomic_write_text(target, '{"old": 1}\n')

    class Unserialisable:
        pass

    with pytest.raises(TypeError):
        with atomic_open(target) as handle:
            handle.write('{"new": ')  # half a file, then the serialisation fails
            json.dump({"value": Unserialisable()}, handle)
    assert target.read_text() == '{"old": 1}\n'
    assert [path.name for path in tmp_path.iterdir()] == ["summary.json"]

    with pytest.raises(TypeError, match="pickle"):
        atomic_torch_save({"lock": __import__("threading").Lock()}, target)
    assert target.read_text() == '{"old": 1}\n'
    assert [path.name for path in tmp_path.iterdir()] == ["summary.json"]


def test_atomic_write_with_a_file_name_writer_keeps_the_suffix_and_cleans_up(tmp_path) -> None:
    seen = []

    def write(temporary) -> None:
        seen.append(temporary)
        temporary.write_text("picture")

    atomic_write_with(tmp_path / "plot.png", write)
    assert seen[0].suffix == ".png" and seen[0].parent == tmp_path and not seen[0].exists()
    assert (tmp_path / "plot.png").read_text() == "picture"

    def fail(temporary) -> None:
        temporary.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write_with(tmp_path / "plot.png", fail)
    assert (tmp_path / "plot.png").read_text() == "picture"
    assert [path.name for path in tmp_path.iterdir()] == ["plot.png"]


def test_the_write_is_flushed_to_disk_before_the_rename(tmp_path, monkeypatch) -> None:
    events = []
    real_fsync, real_replace = files.os.fsync, files.os.replace
    monkeypatch.setattr(files.os, "fsync", lambda fd: (events.append("fsync"), real_fsync(fd))[1])
    monkeypatch.setattr(files.os, "replace", lambda a, b: (events.append("replace"), real_replace(a, b))[1])
    atomic_write_text(tmp_path / "a.txt", "x")
    assert events[:2] == ["fsync", "replace"]  # the file, then the rename (then the folder)
    assert events.count("fsync") in (1, 2)


def test_no_other_module_replaces_files_by_itself() -> None:
    """Every atomic write goes through lemurs.files (a rename of a whole folder or a file
    moved aside is not a write)."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    offenders = []
    for folder in ("lemurs", "tasks", "backbones", "scripts"):
        for path in (root / folder).rglob("*.py"):
            if path.name == "files.py":
                continue
            text = path.read_text()
            if re.search(r"\.tmp(?![-\w])", text) or "fsync" in text:
                offenders.append(str(path.relative_to(root)))
    assert offenders == []


def test_finite_or_none_has_one_home() -> None:
    from lemurs import numbers
    from lemurs.studies import evaluate, evaluation_report, metrics
    from lemurs.training import loggers, summary

    assert summary.finite_or_none is numbers.finite_or_none
    assert evaluate.finite_or_none is numbers.finite_or_none
    assert evaluation_report.finite_or_none is numbers.finite_or_none
    assert not hasattr(loggers, "finite_or_none")
    assert not hasattr(metrics, "finite_or_none")
    finite_or_none = numbers.finite_or_none
    assert finite_or_none(None) is None
    assert finite_or_none(float("nan")) is None
    assert finite_or_none(-math.inf) is None
    assert finite_or_none(torch.tensor(2.5)) == 2.5
    assert finite_or_none(torch.tensor([float("inf")])) is None
    assert finite_or_none(3) == 3.0 and isinstance(finite_or_none(3), float)
