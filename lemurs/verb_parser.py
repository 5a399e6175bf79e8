"""The parser of every ``lemurs`` verb other than ``fit | validate | test``.

:class:`VerbParser` is jsonargparse's ``ArgumentParser`` (the framework behind ``lemurs fit``'s
LightningCLI) used the argparse way: ``add_argument`` with the same option names, help and
defaults. Its help shows each option's own text, and a bad argument is one error naming the
option as typed (``argument --jobs: invalid int value: 'two'``), exit code 2. With
``one_line_errors`` (the default) the error is one line ending in a pointer to ``--help``;
otherwise the usage is printed above it, as argparse does.
"""

from __future__ import annotations

import argparse
import re
import sys
from typing import Any, NoReturn, Sequence

from jsonargparse import ArgumentParser, DefaultHelpFormatter

from lemurs.help_text import fill_paragraphs, plain_text

_PARSER_KEY = re.compile(r'Parser key "([^"]+)"(?: element \d+)?:\s*(.*)', re.DOTALL)
_EXPECTED = re.compile(r"Expected a <class '(\w+)'>\. Got value: (.*)", re.DOTALL)


class VerbHelpFormatter(DefaultHelpFormatter):
    """Each option's help as written (its text already names the default where it matters),
    in plain text; a description (a module's docstring for ``lemurs bench SUITE``) wrapped by
    paragraph, without its markup."""

    def _get_help_string(self, action: argparse.Action) -> str:
        return plain_text(action.help or "")

    def start_section(self, heading: str | None) -> None:
        super().start_section(plain_text(heading) if heading else heading)

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        return fill_paragraphs(text, width, indent)


class VerbParser(ArgumentParser):
    """jsonargparse's ``ArgumentParser`` for a ``lemurs`` verb: argparse options, argparse-style errors."""

    def __init__(self, *args: Any, one_line_errors: bool = True, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", VerbHelpFormatter)
        super().__init__(*args, **kwargs)
        self.one_line_errors = one_line_errors
        self._typed: list[str] = []

    def parse_args(self, args: Sequence[str] | None = None, *rest: Any, **kwargs: Any) -> Any:  # type: ignore[override]
        """Parse ``args`` (default ``sys.argv[1:]``); remembered so that errors name options as typed."""
        self._typed = [str(a) for a in (sys.argv[1:] if args is None else args)]
        return super().parse_args(self._typed, *rest, **kwargs)

    def typed_option(self, key: str, parser: argparse.ArgumentParser | None = None) -> str:
        """The option string of the parser key ``key`` that the user typed (else its first one)."""
        parser = parser or self
        for action in parser._actions:
            if action.dest == key and action.option_strings:
                typed = {word.split("=", 1)[0] for word in self._typed}
                return next((o for o in action.option_strings if o in typed), action.option_strings[0])
        return key

    def explain(self, message: str, parser: argparse.ArgumentParser | None = None) -> str:
        """jsonargparse's message in argparse's words, on one line."""
        match = _PARSER_KEY.match(message.strip())
        if match:
            option = self.typed_option(match.group(1), parser)
            body = " ".join(match.group(2).split())
            expected = _EXPECTED.match(body)
            if expected:
                body = f"invalid {expected.group(1)} value: {expected.group(2)!r}"
            return f"argument {option}: {body}"
        return " ".join(message.split())

    def error(self, message: str, ex: Exception | None = None) -> NoReturn:  # type: ignore[override]
        parser = getattr(ex, "subcommand_parser", None) or self
        text = self.explain(str(message), parser)
        prog = str(parser.prog).replace(" [options]", "")
        if self.one_line_errors:
            self.exit(2, f"{prog}: error: {text} (see '{prog} --help')\n")
        parser.print_usage(sys.stderr)
        self.exit(2, f"{prog}: error: {text}\n")


def parse_or_exit_code(parser: VerbParser, argv: Sequence[str] | None) -> tuple[Any, int | None]:
    """``(arguments, None)``, or ``(None, code)`` after ``--help`` (0) or a printed error (2)."""
    try:
        return parser.parse_args(list(sys.argv[1:] if argv is None else argv)), None
    except SystemExit as stop:
        return None, int(stop.code or 0)


__all__ = ["VerbHelpFormatter", "VerbParser", "parse_or_exit_code"]
