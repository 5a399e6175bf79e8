"""Interaction encoders ("backbones"), installed as ``lemurs.backbones``.

One backbone per file; each registers itself::

    @register_backbone("my_encoder", aliases=("mine",))
    class MyEncoder(Backbone): ...

and is then available by name to :func:`create_backbone`, ``lemurs.create_policy``, the
configs and ``lemurs fit --model.backbone my_encoder``. Other packages register through the
entry-point group ``lemurs.backbones``.
"""

from __future__ import annotations

from typing import Any

from lemurs.registry import Registry

from .base import Backbone, TokenSet

BACKBONES: Registry[Backbone] = Registry("backbone", entry_point_group="lemurs.backbones")

register_backbone = BACKBONES.register


def create_backbone(name: str, **kwargs: Any) -> Backbone:
    """Build a registered backbone by name (case- and ``-``/``_``-insensitive)."""
    return BACKBONES.create(name, **kwargs)


def list_backbones() -> list[str]:
    """Names of every registered backbone, sorted (aliases excluded)."""
    return BACKBONES.names()


def backbone_class(name: str) -> type[Backbone]:
    """The class registered under ``name`` (for its ``any_team_size`` and ``default_j_form``)."""
    return BACKBONES.get(name)  # type: ignore[return-value]


# Built-in backbones register themselves on import.
from . import gnn, gnnsa, graph_transformer, message_passing, mlp, self_attention  # noqa: E402,F401

__all__ = [
    "BACKBONES",
    "Backbone",
    "TokenSet",
    "backbone_class",
    "create_backbone",
    "list_backbones",
    "register_backbone",
]
