"""The task registry, in its own module so that registration never depends on import order.

Every task module imports :func:`register_task` from here (not from the package), so it
registers whichever module is imported first; ``lemurs.tasks`` imports every built-in
task explicitly.
"""

from __future__ import annotations

from typing import Any

from lemurs.registry import Registry

from .base import Task

__all__ = ["TASKS", "create_task", "list_tasks", "register_task"]

TASKS: Registry[Task] = Registry("task", entry_point_group="lemurs.tasks")

register_task = TASKS.register


def create_task(name: str, **options: Any) -> Task:
    """Build a registered task by name (case- and ``-``/``_``-insensitive)."""
    return TASKS.create(name, **options)


def list_tasks() -> list[str]:
    """Names of every registered task, sorted."""
    return TASKS.names()
