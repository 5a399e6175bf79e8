"""The package metadata, scripts and README commands: no warnings, no stray files in the root."""

from __future__ import annotations

import re
import shlex
import tomllib
from pathlib import Path

from lemurs.bench import default_json_path
from lemurs.data import generate_main

REPOSITORY = Path(__file__).resolve().parents[1]


def ignored_folders() -> list[str]:
    """The repository-root folders .gitignore ignores (``/runs/`` -> ``runs``)."""
    lines = (REPOSITORY / ".gitignore").read_text().splitlines()
    return [line.strip("/") for line in lines if line.startswith("/") and line.endswith("/")]


def readme_commands() -> list[list[str]]:
    text = (REPOSITORY / "README.md").read_text()
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.DOTALL):
        for line in block.splitlines():
            line = line.split("#", 1)[0].strip()
            if line.startswith("lemurs "):
                for part in line.split("&&"):
                    commands.append(shlex.split(part))
    return commands


def under_ignored_folder(path: str) -> bool:
    first = Path(path).parts[0]
    return first in ignored_folders()


def test_license_is_an_spdx_string_that_the_required_setuptools_accepts() -> None:
    project = tomllib.loads((REPOSITORY / "pyproject.toml").read_text())
    assert project["project"]["license"] == "MIT"
    (requirement,) = [r for r in project["build-system"]["requires"] if r.startswith("setuptools")]
    minimum = re.search(r">=\s*(\d+)", requirement)
    assert minimum and int(minimum.group(1)) >= 77  # SPDX strings need setuptools 77


def test_readme_commands_write_only_under_ignored_folders() -> None:
    commands = readme_commands()
    assert any(c[:2] == ["lemurs", "generate"] for c in commands) and any(c[:2] == ["lemurs", "bench"] for c in commands)
    written = []
    for command in commands:
        for option in ("--plot", "--out", "--json", "--sweep-dir", "--run_root"):
            if option in command:
                written.append(command[command.index(option) + 1])
        if command[:2] == ["lemurs", "bench"] and "--json" not in command:
            written.append(default_json_path(command[2]))
    assert written, "the README shows commands that write files"
    for path in written:
        assert under_ignored_folder(path), f"{path} would be an untracked file in the repository"


def test_main_script_names_the_files_evaluate_writes() -> None:
    header = "".join(line for line in (REPOSITORY / "scripts" / "main.sh").read_text().splitlines(True) if line.startswith("#"))
    assert "evaluation.md" in header and "evaluation.json" in header
    assert "report.md" not in header and "report.json" not in header


def test_generate_plot_creates_its_folder(tmp_path: Path) -> None:
    picture = tmp_path / "outputs" / "demos.png"
    arguments = ["--task", "fixed_swapping", "--trajectories", "2", "--samples", "10", "--quiet"]
    assert generate_main([*arguments, "--out", str(tmp_path / "cache"), "--plot", str(picture)]) == 0
    assert picture.is_file() and picture.read_bytes()[:4] == b"\x89PNG"
