"""The ``lemurs`` command dispatcher: verbs, help and errors."""

from __future__ import annotations

import pytest

from lemurs import cli


def test_usage_lists_every_verb(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    for verb in cli.VERBS:
        assert verb in out


def test_bare_lemurs_prints_the_usage_as_an_error(capsys):
    assert cli.main([]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "fit" in captured.err and "evaluate" in captured.err


def test_unknown_verb_names_the_valid_ones(capsys):
    assert cli.main(["trian"]) == 2
    err = capsys.readouterr().err
    assert "unknown verb 'trian'" in err and "fit" in err and "evaluate" in err


def test_list_prints_tasks_and_backbones(capsys):
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    assert "fixed_swapping" in out and "flocking" in out
    assert "self_attention (alias lemurs)" in out and "gnnsa" in out


@pytest.mark.parametrize("verb", ["generate", "evaluate", "sweep", "compare"])
def test_every_verb_has_help(verb, capsys):
    try:
        code = cli.main([verb, "--help"])
    except SystemExit as exit_:  # argparse's own --help
        code = exit_.code
    assert code == 0
    assert "usage" in capsys.readouterr().out.lower()


def test_bench_lists_suites_and_rejects_unknown(capsys):
    assert cli.main(["bench", "--help"]) == 0
    assert "train-step" in capsys.readouterr().out
    assert cli.main(["bench", "trainstep"]) == 2
    assert "valid suites" in capsys.readouterr().err


def test_the_bench_suites_are_listed_in_one_place(capsys):
    """The top-level usage points to ``lemurs bench --help``, which lists every suite."""
    from lemurs.bench import SUITES

    assert cli.main(["--help"]) == 0
    usage = capsys.readouterr().out
    assert "lemurs bench --help lists the suites" in usage and "train-step" not in usage
    cli.main(["bench", "--help"])
    listed = capsys.readouterr().out
    assert all(name in listed for name in SUITES)
