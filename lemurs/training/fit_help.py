"""``lemurs fit | validate | test --help`` and their one-line option errors.

* :class:`LemursArgumentParser` — LightningCLI's parser whose help lists the project's
  options first (run options, checkpoint, ``--model.*``, ``--data.*``, ``--tuning.*``), each
  with a line of help, and Lightning's Trainer options (``--trainer.*``) after them, the ones a
  run sets first, each with the first sentence of Lightning's help; a short usage line instead
  of every option and no "Linked arguments" section. :class:`LemursHelpFormatter` writes it
  as plain text (:func:`lemurs.help_text.plain_text`).
* :func:`explain_parse_error` — jsonargparse's multi-line messages as one line naming the
  option the user typed (``--data.robots``, not the linked ``model.robots``) and, for an
  unknown option, the valid ones.
"""

from __future__ import annotations

import argparse
import difflib
import re
from pathlib import Path
from typing import Any, Iterable

from jsonargparse import DefaultHelpFormatter
from lightning.pytorch.cli import LightningArgumentParser

from lemurs.help_text import fill_paragraphs, first_sentence, plain_text

#: ``data.*`` options that are linked into the model (set once, under ``data.``).
LINKED_KEYS = ("task", "robots", "variant", "step")

#: Help of the options whose docstrings give none (or Lightning's, which does not apply here).
OPTION_HELP = {
    "--data.task": "task whose expert demonstrations are learned (also the model's task).",
    "--data.robots": "team size of the demonstrations and of the policy (a positive integer).",
    "--data.variant": "expert variant: release (default) or paper.",
    "--data.trajectories": "trajectories per split of the generated dataset (training and evaluation).",
    "--data.samples": "samples per demonstrated trajectory (the horizon is samples x step).",
    "--data.step": "Euler step of the demonstrations and of the policy's rollouts, in seconds.",
    "--data.data_seed": "seed of the generated dataset (the same seed reuses the cached dataset).",
    "--model.dynamics": "what the rollout integrates: the robots' own dynamics under the policy's control "
    "(robots: p' = v, v' = u) or the port-Hamiltonian closed loop (desired: x' = (J - R) grad H).",
    "--seed_everything": "seed of the weights and the training batches (true: a random seed, recorded in the run).",
    "--weights_only": "load checkpoints as plain tensors only (default: true for lemurs checkpoints).",
    "--trainer.max_steps": "optimizer steps to train for (-1: no limit; the training data is endless, so a run "
    "stops at max_steps or max_time).",
    "--trainer.val_check_interval": "training steps between validations (an integer, with "
    "check_val_every_n_epoch null: the training data is endless).",
}
CKPT_PATH_HELP = {
    "fit": "resume training: 'last' continues --run_name's run from its checkpoints/last.ckpt "
    "(the run must exist; a run that already reached --trainer.max_steps is left as it is); "
    "a .ckpt file inside a run resumes that run; any other .ckpt file starts a new run from its weights.",
    "validate": "the checkpoint to validate: a .ckpt file, or 'last' / 'best' of --run_name's run.",
    "test": "the checkpoint to test: a .ckpt file, or 'last' / 'best' of --run_name's run.",
}
TRAINER_PREFIX = "--trainer."
#: Lightning Trainer options listed first in ``--help`` (the ones a run of this project sets).
TRAINER_FIRST = (
    "max_steps", "max_time", "val_check_interval", "check_val_every_n_epoch", "num_sanity_val_steps",
    "log_every_n_steps", "enable_progress_bar", "enable_model_summary", "accelerator", "devices",
    "strategy", "precision", "gradient_clip_val",
)  # fmt: skip
#: Titles of the help's sections, by rank (see :func:`_rank`).
SECTION_TITLES = {
    1: "Checkpoint",
    2: "Model (--model.*)",
    3: "Data (--data.*)",
    4: "Closed-loop tuning after imitation (--tuning.*; off unless --tuning.steps > 0)",
    5: "Lightning Trainer options (--trainer.*; the project's options are above)",
}
TRAINER_DESCRIPTION = (
    "Each with the first sentence of Lightning's help; --trainer.callbacks.help CLASS (logger, "
    "profiler, plugins, accelerator, strategy alike) shows a class's own options."
)
_KNOWN_SUBCLASSES = re.compile(r", known subclasses: [^)]*\)$")


class LemursHelpFormatter(DefaultHelpFormatter):
    """jsonargparse's help formatter writing plain text: docstring markup removed, Lightning's
    Trainer options with the first sentence of their help and without the list of known
    subclasses, descriptions wrapped by paragraph."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = super()._get_help_string(action)
        cut = max(text.rfind(" (type: "), text.rfind(" (default: "), text.rfind(" (required"))
        body, suffix = (text[:cut], text[cut:]) if cut >= 0 else (text, "")
        body = plain_text(body)
        if str(action.dest).startswith("trainer."):
            body = first_sentence(body)
        return body + _KNOWN_SUBCLASSES.sub(")", suffix)

    def _format_action(self, action: argparse.Action) -> str:
        if str(action.dest).startswith("trainer.") and all(o.endswith(".help") for o in action.option_strings or [""]):
            return ""  # --trainer.X.help: named once, in the section's description
        return super()._format_action(action)

    def start_section(self, heading: str | None) -> None:
        super().start_section(plain_text(heading) if heading else heading)

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        return fill_paragraphs(text, width, indent)


def _first_option(group: Any) -> str:
    for action in getattr(group, "_group_actions", []):
        if action.option_strings:
            return action.option_strings[-1]
    return ""


def _rank(group: Any) -> int:
    """Help order: run options, checkpoint, model, data, tuning, then Lightning's Trainer."""
    option = _first_option(group)
    if option.startswith(TRAINER_PREFIX) or option == "--trainer":
        return 5
    if option.startswith("--tuning"):
        return 4
    if option.startswith("--model"):
        return 2
    if option.startswith("--data"):
        return 3
    if option == "--ckpt_path":
        return 1
    return 0


def _trainer_order(action: argparse.Action) -> int:
    """``--trainer CONFIG`` first, then :data:`TRAINER_FIRST`, then Lightning's order."""
    head, _, name = str(action.dest).partition(".")
    if not name:
        return -1
    return TRAINER_FIRST.index(name) if name in TRAINER_FIRST else len(TRAINER_FIRST)


class LemursArgumentParser(LightningArgumentParser):
    """LightningCLI's parser with the project's options first in ``--help``, as plain text
    (parsing unchanged)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", LemursHelpFormatter)
        super().__init__(*args, **kwargs)

    def format_help(self, *args: Any, **kwargs: Any) -> str:
        subcommand = str(self.prog).split()[-1] if self.prog else ""
        if subcommand not in CKPT_PATH_HELP:  # the top-level parser
            return super().format_help(*args, **kwargs)
        for option, text in {**OPTION_HELP, "--ckpt_path": CKPT_PATH_HELP[subcommand]}.items():
            action = self._option_string_actions.get(option)
            if action is not None:
                action.help = text
        groups = list(self._action_groups)
        usage, description = self.usage, self.description
        links = getattr(self, "_links_group", None)
        shown = [group for group in groups if group is not links and getattr(group, "_group_actions", None)]
        saved = [(group, group.title, group.description, list(group._group_actions)) for group in shown]
        for group in shown:
            rank = _rank(group)
            group.title = SECTION_TITLES.get(rank, group.title)
            if rank in (2, 3) and group.description is None and saved[shown.index(group)][1]:
                group.description = saved[shown.index(group)][1]  # the class's one-line docstring
            if rank == 5:
                group.description = TRAINER_DESCRIPTION
                group._group_actions.sort(key=_trainer_order)
        self._action_groups = sorted(shown, key=_rank)
        self.usage = f"lemurs {subcommand} [--config FILE.yaml ...] [--OPTION VALUE ...]"
        self.description = (
            f"{description or ''} The project's options come first; Lightning's Trainer options "
            "(--trainer.*) follow them. Options are dotted keys of the YAML config "
            "(--data.robots 8 is data: {robots: 8}); data.task, data.robots, data.variant and "
            "data.step also set the model's."
        ).strip()
        try:
            return super().format_help(*args, **kwargs)
        finally:
            self._action_groups, self.usage, self.description = groups, usage, description
            for group, title, group_description, actions in saved:
                group.title, group.description, group._group_actions = title, group_description, actions


# ---------------------------------------------------------------------------------------
# One-line errors
# ---------------------------------------------------------------------------------------

_PARSER_KEY = re.compile(r'Parser key "([^"]+)":\s*(.*)', re.DOTALL)
_UNRECOGNIZED = re.compile(r"unrecognized arguments:\s*(.*)", re.IGNORECASE | re.DOTALL)


def user_option(key: str) -> str:
    """The option a user typed for a parser key (``model.robots`` is set by ``--data.robots``)."""
    head, _, tail = key.partition(".")
    if head == "model" and tail in LINKED_KEYS:
        key = f"data.{tail}"
    return f"--{key}"


def _condense(body: str) -> str:
    lines = [line.strip() for line in body.strip().splitlines() if line.strip()]
    given = next((line.split(":", 1)[1].strip() for line in lines if line.startswith("Given value:")), None)
    errors = [line[2:] for line in lines if line.startswith("- ") and "NoneType" not in line]
    if errors:
        text = errors[0]
        if given is not None:
            text = f"got {given!r}: {text}"
        return text
    return " ".join(lines)


def valid_options(options: Iterable[str], prefix: str) -> list[str]:
    """The options of a parser under ``prefix`` (``--trainer.``), sorted."""
    return sorted(
        o
        for o in set(options)
        if o.startswith(prefix) and "." not in o[len(prefix):] and ":" not in o and not o.endswith("+")
    )


def unknown_option_message(option: str, options: Iterable[str]) -> str:
    """``unknown option --trainer.max_stepz (did you mean …?); valid --trainer.* options: …``."""
    options = [o for o in options if o.startswith("--")]
    head = option.split(".")[0] + "." if "." in option else "--"
    close = difflib.get_close_matches(option, options, n=1, cutoff=0.6)
    hint = f" (did you mean {close[0]}?)" if close else ""
    same_group = valid_options(options, head) if head != "--" else []
    if not same_group:
        same_group = sorted({o.split(".")[0] for o in options if o.startswith("--") and len(o) > 3})
        head = ""
    where = f"valid {head}* options" if head else "valid options"
    return f"unknown option {option}{hint}; {where}: {', '.join(same_group)}"


def config_files(arguments: Iterable[str]) -> list[str]:
    """The ``--config`` files among command-line ``arguments``, in order."""
    words, files = list(arguments), []
    for index, word in enumerate(words):
        if word == "--config" and index + 1 < len(words):
            files.append(words[index + 1])
        elif word.startswith("--config="):
            files.append(word.split("=", 1)[1])
    return files


def name_the_yaml_file(message: str, arguments: Iterable[str]) -> str:
    """A YAML syntax error says ``"<unicode string>"`` where the file was: put in the first
    ``--config`` file that does not parse."""
    if "<unicode string>" not in message:
        return message
    import yaml

    for name in config_files(arguments):
        try:
            yaml.safe_load(Path(name).read_text())
        except yaml.YAMLError:
            return message.replace('"<unicode string>"', repr(name)).replace("<unicode string>", name)
        except OSError:
            continue
    return message


def explain_parse_error(message: str, options: Iterable[str] = (), arguments: Iterable[str] = ()) -> str:
    """A jsonargparse error as one line naming the user's option (and the valid ones), and the
    config file of a YAML syntax error."""
    text = name_the_yaml_file(str(message), arguments)
    match = _PARSER_KEY.search(text)
    if match:
        return f"{user_option(match.group(1))}: {_condense(match.group(2))}"
    match = _UNRECOGNIZED.search(text)
    if match:
        words = match.group(1).split()
        unknown = next((w.split("=")[0] for w in words if w.startswith("--")), words[0] if words else "")
        return unknown_option_message(unknown, options)
    return " ".join(text.split())


def parser_options(parser: argparse.ArgumentParser, subcommand: str | None) -> list[str]:
    """Every option string of ``parser`` (of its ``subcommand`` parser when it has subcommands)."""
    target = parser
    if subcommand is not None:
        for action in parser._actions:
            choices = getattr(action, "choices", None)
            if isinstance(choices, dict) and subcommand in choices:
                target = choices[subcommand]
                break
    return list(target._option_string_actions)
