"""Demonstration tasks (method §2), installed as ``lemurs.tasks``.

One task per file, with its expert; each registers itself through
:mod:`lemurs.tasks.registry` (``docs/adding-a-task.md``)::

    from lemurs.tasks import create_task, list_tasks
    task = create_task("fixed_swapping", robots=4, variant="release")

Tasks depend only on :mod:`~lemurs.tasks.base` (the :class:`Task` interface and the robot
dynamics), :mod:`~lemurs.tasks.graphs`, the shared :mod:`~lemurs.tasks.swapping` base and
the registry. Other packages register through the entry-point group ``lemurs.tasks``.
"""

from __future__ import annotations

from .base import Task
from .graphs import Graph
from .registry import TASKS, create_task, list_tasks, register_task

# The built-in tasks, each registering itself on import (in any order).
from . import fixed_swapping, flocking, time_varying_swapping  # noqa: E402,F401,I001

__all__ = ["Graph", "Task", "TASKS", "create_task", "list_tasks", "register_task"]
