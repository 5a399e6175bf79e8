"""The numbers of ``--trainer.*`` checked before a run claims its directory.

Lightning checks most of them only when the Trainer is built (after the run directory is
claimed, with a traceback) and some not at all (``--trainer.log_every_n_steps 0``). Here each
is checked against what Lightning accepts and what the project's endless training data
allows, and a bad one is a :class:`~lemurs.training.errors.ConfigError` naming the option,
the value and the valid values.
"""

from __future__ import annotations

import re
from datetime import timedelta
from typing import Any, Callable, Mapping

from lemurs.training.errors import ConfigError

__all__ = ["TRAINER_RULES", "check_trainer_options"]


def _integer(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _at_least(low: int, optional: bool = True) -> Callable[[Any], bool]:
    return lambda value: (optional and value is None) or (_integer(value) and value >= low)


def _fraction_or_count(value: Any) -> bool:
    if value is None or (_integer(value) and value >= 0):
        return True
    return isinstance(value, float) and 0.0 <= value <= 1.0


def _duration(value: Any) -> bool:
    """What Lightning reads as a duration: ``DD:HH:MM:SS``, a timedelta or its keyword arguments."""
    if isinstance(value, str):
        return re.fullmatch(r"\d+:\d+:\d+:\d+", value.strip()) is not None
    return isinstance(value, (dict, timedelta))


def _validation_interval(value: Any) -> bool:
    """Training steps (the data is endless, so an epoch fraction never comes) or a duration."""
    return value is None or (_integer(value) and value >= 1) or _duration(value)


def _devices(value: Any) -> bool:
    if isinstance(value, str) and value.strip().lstrip("-").isdigit():
        value = int(value)
    if _integer(value):
        return value >= 1 or value == -1
    return isinstance(value, (str, list, tuple))


def _non_negative_number(value: Any) -> bool:
    return value is None or (isinstance(value, (int, float)) and not isinstance(value, bool) and value >= 0)


#: option -> (is the value valid, the valid values in words)
TRAINER_RULES: dict[str, tuple[Callable[[Any], bool], str]] = {
    "max_steps": (_at_least(-1, optional=False), "an integer ≥ 0, or -1 for no limit"),
    "min_steps": (_at_least(0), "an integer ≥ 0, or null"),
    "max_epochs": (_at_least(-1), "an integer ≥ 0, -1 for no limit, or null"),
    "min_epochs": (_at_least(0), "an integer ≥ 0, or null"),
    "max_time": (lambda value: value is None or _duration(value), "a duration DD:HH:MM:SS, or null"),
    "val_check_interval": (
        _validation_interval,
        "a positive integer (training steps between validations: the training data is endless), "
        "a duration DD:HH:MM:SS, or null",
    ),
    "check_val_every_n_epoch": (_at_least(1), "a positive integer, or null"),
    "log_every_n_steps": (_at_least(1), "a positive integer, or null"),
    "num_sanity_val_steps": (_at_least(-1), "an integer ≥ 0, -1 for all validation batches, or null"),
    "accumulate_grad_batches": (_at_least(1, optional=False), "a positive integer"),
    "limit_val_batches": (_fraction_or_count, "a fraction in [0, 1], an integer ≥ 0, or null"),
    "limit_test_batches": (_fraction_or_count, "a fraction in [0, 1], an integer ≥ 0, or null"),
    "limit_train_batches": (_fraction_or_count, "a fraction in [0, 1], an integer ≥ 0, or null"),
    "gradient_clip_val": (_non_negative_number, "a number ≥ 0, or null"),
    "num_nodes": (_at_least(1, optional=False), "a positive integer"),
    "devices": (_devices, "a positive integer, -1 for all, a list of device indices, or auto"),
}


def check_trainer_options(trainer: Mapping[str, Any]) -> None:
    """Raise :class:`ConfigError` for the first ``trainer`` number Lightning or the run rejects,
    e.g. ``--trainer.max_steps: got -5; valid: an integer ≥ 0, or -1 for no limit``."""
    for key, (valid, words) in TRAINER_RULES.items():
        if key in trainer and not valid(trainer[key]):
            raise ConfigError(f"--trainer.{key}: got {trainer[key]!r}; valid: {words}")
