"""lemurs: learning distributed multi-robot interactions with port-Hamiltonian neural ODEs.

The docstrings' citations "method §N" refer to the sections of docs/method.md, the method as
implemented (dynamics, tasks and experts, the head, training and evaluation).

The public API::

    import lemurs
    task = lemurs.create_task("fixed_swapping", robots=4)
    policy = lemurs.create_policy("self_attention", task)
    state, goal = task.sample_initial(8)
    trajectory = policy.rollout(state, goal, steps=250)   # [251, 8, 4, 4]
"""

from __future__ import annotations

__version__ = "0.1.0"

from lemurs.backbones import Backbone, TokenSet, create_backbone, list_backbones, register_backbone
from lemurs.tasks import Task, create_task, list_tasks, register_task
from lemurs.head import PortHamiltonianPolicy, create_policy

__all__ = [
    "Backbone",
    "PortHamiltonianPolicy",
    "Task",
    "TokenSet",
    "create_backbone",
    "create_policy",
    "create_task",
    "list_backbones",
    "list_tasks",
    "register_backbone",
    "register_task",
]
