"""The two errors of a sweep: a bad spec, and a sweep that cannot run."""

from __future__ import annotations


class SweepSpecError(ValueError):
    """A malformed sweep spec; raised before anything runs."""


class SweepError(RuntimeError):
    """A sweep that cannot run (missing launcher, busy sweep directory, no matching run)."""


__all__ = ["SweepError", "SweepSpecError"]
