"""``lemurs fit | validate | test --help`` and their one-line option errors.

* :class:`LemursArgumentParser` — LightningCLI's parser whose help lists the project's
  options first (run options, checkpoint, ``--model.*``, ``--data.*``), each with a line of
  help, and Lightning's Trainer options (``--trainer.*``) after them, with a short usage line
  instead of every option and without jsonargparse's "Linked arguments" section.
* :func:`explain_parse_error` — jsonargparse's multi-line messages as one line naming the
  option the user typed (``--data.robots``, not the linked ``model.robots``) and, for an
  unknown option, the valid ones.
"""

from __future__ import annotations

import argparse
import difflib
import re
from typing import Any, Iterable

from lightning.pytorch.cli import LightningArgumentParser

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
}
CKPT_PATH_HELP = {
    "fit": "resume training: 'last' continues --run_name's run from its checkpoints/last.ckpt "
    "(the run must exist; a run that already reached --trainer.max_steps is left as it is); "
    "a .ckpt file inside a run resumes that run; any other .ckpt file starts a new run from its weights.",
    "validate": "the checkpoint to validate: a .ckpt file, or 'last' / 'best' of --run_name's run.",
    "test": "the checkpoint to test: a .ckpt file, or 'last' / 'best' of --run_name's run.",
}
TRAINER_PREFIX = "--trainer."


def _first_option(group: Any) -> str:
    for action in getattr(group, "_group_actions", []):
        if action.option_strings:
            return action.option_strings[-1]
    return ""


def _rank(group: Any) -> int:
    """Help order: run options, checkpoint, model, data, then Lightning's Trainer."""
    option = _first_option(group)
    if option.startswith(TRAINER_PREFIX) or option == "--trainer":
        return 4
    if option.startswith("--model"):
        return 2
    if option.startswith("--data"):
        return 3
    if option == "--ckpt_path":
        return 1
    return 0


class LemursArgumentParser(LightningArgumentParser):
    """LightningCLI's parser with the project's options first in ``--help`` (parsing unchanged)."""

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
        for group in shown:
            if _rank(group) == 4:
                group.title = "Lightning Trainer options (--trainer.*; the project's options are above)"
            elif _rank(group) == 1:
                group.title = "Checkpoint"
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


def explain_parse_error(message: str, options: Iterable[str] = ()) -> str:
    """A jsonargparse error as one line naming the user's option (and the valid ones)."""
    text = str(message)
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
