"""Demonstration tasks (spec §2), installed as ``lemurs.tasks``.

One task per file; each registers itself with :func:`register_task`::

    from lemurs.tasks import create_task, list_tasks
    task = create_task("fixed_swapping", robots=4, variant="release")
"""

from __future__ import annotations

from typing import Any

from lemurs.registry import Registry

from .common import Graph, Task

TASKS: Registry[Task] = Registry("task", entry_point_group="lemurs.tasks")

register_task = TASKS.register


def create_task(name: str, **options: Any) -> Task:
    """Build a registered task by name (case- and ``-``/``_``-insensitive)."""
    return TASKS.create(name, **options)


def list_tasks() -> list[str]:
    """Names of every registered task, sorted."""
    return TASKS.names()


# Built-in tasks register themselves on import.
from . import fixed_swapping, flocking, time_varying_swapping  # noqa: E402,F401

__all__ = ["Graph", "Task", "TASKS", "create_task", "list_tasks", "register_task"]
