"""``lemurs fit`` arguments checked as a real run checks them, building nothing (``lemurs sweep``)."""

from __future__ import annotations

import warnings
from typing import Sequence

from jsonargparse import ArgumentError

from lemurs.training.errors import ArgumentsChecked, ConfigError
from lemurs.training.fit_help import explain_parse_error, parser_options
from lemurs.training.lightning_cli import LemursCLI

__all__ = ["check_fit_arguments"]


def check_fit_arguments(argument_lists: Sequence[Sequence[str]]) -> list[str | None]:
    """Parse and validate ``lemurs fit`` argument lists as real runs would, running nothing.

    Returns one entry per list: ``None`` when it is valid, else the one-line error that
    ``lemurs fit`` would print (unknown options with the valid ones, bad values, names that
    are not registered, a model that cannot be built). The parser is built once.
    """
    cli: LemursCLI | None = None
    errors: list[str | None] = []
    for arguments in argument_lists:
        arguments = ["fit", *[str(argument) for argument in arguments]]
        try:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="LightningCLI's args parameter is intended")
                if cli is None or not hasattr(cli, "parser"):
                    cli = LemursCLI.__new__(LemursCLI)
                    cli._check_only = True
                    LemursCLI.__init__(cli, args=arguments)
                else:
                    cli.parse_arguments(cli.parser, arguments)
                    cli.subcommand = "fit"
                    cli._validate(cli.config["fit"])
        except ArgumentsChecked:
            errors.append(None)
        except ArgumentError as error:
            errors.append(explain_parse_error(str(error), parser_options(cli.parser, "fit")))
        except ConfigError as error:
            errors.append(str(error))
        else:
            errors.append(None)
    return errors
