"""Help texts are plain text: no docstring markup in any verb's ``--help``."""

from __future__ import annotations

import re

import pytest

from lemurs import cli
from lemurs.bench import SUITES
from lemurs.help_text import fill_paragraphs, first_sentence, plain_text

#: reStructuredText a terminal should never show: literals, roles, interpreted text.
MARKUP = re.compile(r"``|:[a-z]+:`|`")


def help_of(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    try:
        code = cli.main(argv)
    except SystemExit as stop:  # argparse's --help
        code = stop.code
    captured = capsys.readouterr()
    assert code == 0, captured.err
    return captured.out


@pytest.mark.parametrize(
    "text, expected",
    [
        ("``0`` (the default) leaves it out", "0 (the default) leaves it out"),
        (":func:`~lemurs.training.finetune.finetune` after imitation", "finetune() after imitation"),
        (":func:`lemurs.checkpoints.run_policy_checkpoint`", "lemurs.checkpoints.run_policy_checkpoint()"),
        ("(:class:`~lemurs.head.PortHamiltonianPolicy`)", "(PortHamiltonianPolicy)"),
        ("as a :class:`datetime.timedelta`", "as a datetime.timedelta"),
        ("(:mod:`lemurs.compiled`)", "(lemurs.compiled)"),
        (":data:`TRAINER_FIRST` and :meth:`~lightning.pytorch.core.LightningModule.log`", "TRAINER_FIRST and log()"),
        (":paramref:`~lightning.pytorch.trainer.trainer.Trainer.callbacks`", "callbacks"),
        (":class:`the policy <lemurs.head.PortHamiltonianPolicy>`", "the policy"),
        ("after every `N` training epochs", "after every N training epochs"),
        ("see `the docs <https://example.org>`_", "see the docs (https://example.org)"),
        ("The layout::", "The layout:"),
        ("``\"matched\"`` or ``\"paper\"``", '"matched" or "paper"'),
    ],
)
def test_plain_text_turns_markup_into_words(text: str, expected: str) -> None:
    assert plain_text(text) == expected


def test_first_sentence_skips_abbreviations_and_parentheses() -> None:
    text = "Runs n batches (ie. a sort of unit test. Really) of train, e.g. Val. Default: False."
    assert first_sentence(text) == "Runs n batches (ie. a sort of unit test. Really) of train, e.g. Val."
    assert first_sentence("One sentence only") == "One sentence only"


def test_fill_paragraphs_keeps_paragraphs_and_bullets() -> None:
    text = "First ``para`` of\nwords.\n\n- one item\n  continued\n- two\n\nLast."
    assert fill_paragraphs(text, 40, "  ") == "  First para of words.\n\n  - one item continued\n  - two\n\n  Last."


VERB_HELPS = [[verb, "--help"] for verb in cli.VERBS if verb != "list"]
VERB_HELPS += [["cache", "list", "--help"], ["cache", "clear", "--help"]]
VERB_HELPS += [["bench", suite, "--help"] for suite in SUITES]


@pytest.mark.parametrize("argv", VERB_HELPS, ids=" ".join)
def test_every_help_is_plain_text(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    text = help_of(argv, capsys)
    assert "usage" in text.lower()
    found = sorted({line.strip() for line in text.splitlines() if MARKUP.search(line)})
    assert not found, f"markup in {' '.join(argv)}: {found[:5]}"


def test_fit_help_is_short_and_finds_the_common_trainer_options_first(capsys: pytest.CaptureFixture[str]) -> None:
    text = help_of(["fit", "--help"], capsys)
    lines = text.splitlines()
    assert len(lines) < 450
    assert "known subclasses" not in text and ".help CLASS_PATH_OR_NAME" not in text
    trainer = lines.index(next(line for line in lines if line.startswith("Lightning Trainer options")))
    options = [m.group(1) for line in lines[trainer:] if (m := re.match(r"^  (--trainer\.\w+)", line))]
    assert options[:3] == ["--trainer.max_steps", "--trainer.max_time", "--trainer.val_check_interval"]
    assert len(options) > 30  # every Trainer option stays listed
    for title in ("Model (--model.*):", "Data (--data.*):", "Closed-loop tuning after imitation (--tuning.*"):
        assert any(line.startswith(title) for line in lines), title
