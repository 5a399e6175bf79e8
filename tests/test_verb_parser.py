"""The parser of every verb but fit/validate/test (jsonargparse's ArgumentParser): argparse's
options and help, errors naming the option as typed, exit code 2."""

from __future__ import annotations

import jsonargparse
import pytest

from lemurs import cli
from lemurs.verb_parser import VerbParser


def parser(one_line: bool = True) -> VerbParser:
    built = VerbParser(prog="lemurs try", description="A verb.", one_line_errors=one_line)
    built.add_argument("target", nargs="?", help="what to try")
    built.add_argument("--jobs", type=int, default=1, help="parallel jobs (default 1)")
    built.add_argument("--plot-robots", "--plot_robots", dest="plot_robots", type=int, nargs="+", metavar="N", help="team sizes")
    built.add_argument("--mode", choices=("fast", "slow"), default="fast", help="how")
    built.add_argument("--only", action="append", help="repeatable")
    built.add_argument("--quiet", action="store_true", help="say less")
    return built


def test_it_is_jsonargparse_and_parses_as_argparse_does() -> None:
    assert isinstance(parser(), jsonargparse.ArgumentParser)
    args = parser().parse_args(["x", "--jobs", "3", "--plot_robots", "4", "8", "--only", "a", "--only", "b", "--quiet"])
    assert (args.target, args.jobs, args.plot_robots, args.only, args.quiet, args.mode) == ("x", 3, [4, 8], ["a", "b"], True, "fast")
    args = parser().parse_args([])
    assert (args.target, args.jobs, args.plot_robots, args.only, args.quiet) == (None, 1, None, None, False)
    assert parser().parse_args(["2024"]).target == "2024"  # untyped values stay text


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["--jobs", "two"], "argument --jobs: invalid int value: 'two'"),
        (["--plot-robots", "4", "x"], "argument --plot-robots: invalid int value: 'x'"),
        (["--plot_robots", "x"], "argument --plot_robots: invalid int value: 'x'"),
        (["--mode", "quick"], "argument --mode: invalid choice: 'quick' (choose from 'fast', 'slow')"),
        (["--bogus"], "unrecognized arguments: --bogus"),
    ],
)
def test_errors_name_the_option_as_typed_in_one_line(argv, expected, capsys) -> None:
    with pytest.raises(SystemExit) as stop:
        parser().parse_args(argv)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err == f"lemurs try: error: {expected} (see 'lemurs try --help')\n"


def test_without_one_line_errors_the_usage_comes_first(capsys) -> None:
    with pytest.raises(SystemExit) as stop:
        parser(one_line=False).parse_args(["--jobs", "two"])
    assert stop.value.code == 2
    lines = capsys.readouterr().err.splitlines()
    assert lines[0].startswith("usage: lemurs try") and lines[-1] == "lemurs try: error: argument --jobs: invalid int value: 'two'"


def test_help_shows_each_option_as_written(capsys) -> None:
    with pytest.raises(SystemExit) as stop:
        parser().parse_args(["--help"])
    assert stop.value.code == 0
    out = capsys.readouterr().out
    assert "parallel jobs (default 1)\n" in out and "--plot-robots N [N ...]" in out
    assert "type:" not in out and "default: " not in out


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["sweep", "spec.yaml", "--jobs", "two"], "lemurs sweep: error: argument --jobs: invalid int value: 'two'"),
        (["evaluate", "x", "--plot_robots", "q"], "lemurs evaluate: error: argument --plot_robots: invalid int value: 'q'"),
        (["compare", "x", "--bogus"], "lemurs compare: error: unrecognized arguments: --bogus"),
        (["cache", "clear", "--robots", "x"], "lemurs cache clear: error: argument --robots: invalid int value: 'x'"),
        (["bench", "rollout", "--steps", "x"], "lemurs bench rollout: error: argument --steps: invalid int value: 'x'"),
    ],
)
def test_every_verb_reports_a_bad_option_with_exit_code_2(argv, expected, capsys) -> None:
    assert cli.main(argv) == 2
    assert expected in capsys.readouterr().err
