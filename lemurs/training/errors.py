"""The errors of training and of the ``lemurs fit | validate | test`` CLI."""

from __future__ import annotations

__all__ = ["ArgumentsChecked", "ConfigError", "TrainingDiverged"]


class TrainingDiverged(RuntimeError):
    """A non-finite loss, state or gradient stopped training.

    Attributes:
        step: the global step (optimizer steps taken) at which it happened.
        what: what was not finite.
    """

    def __init__(self, step: int, what: str) -> None:
        self.step = step
        self.what = what
        super().__init__(f"training diverged at step {step}: {what}")


class ConfigError(ValueError):
    """A configuration rejected before any data generation or training starts."""



class ArgumentsChecked(Exception):
    """Stops a check-only CLI once its config is validated (:mod:`lemurs.training.fit_check`)."""

