"""Interaction encoders ("backbones"), installed as ``lemurs.backbones``.

One backbone per file; each registers itself through :mod:`lemurs.backbones.registry`::

    @register_backbone("my_encoder", aliases=("mine",))
    class MyEncoder(Backbone): ...

and is then available by name to :func:`create_backbone`, ``lemurs.create_policy``, the
configs and ``lemurs fit --model.backbone my_encoder``. Backbones depend only on
:mod:`~lemurs.backbones.base`, :mod:`~lemurs.backbones.registry` and the shared
:mod:`~lemurs.backbones.layers`, never on each other. Other packages register through the
entry-point group ``lemurs.backbones``.
"""

from __future__ import annotations

from .base import Backbone, TokenSet
from .registry import BACKBONES, backbone_class, create_backbone, list_backbones, register_backbone

# The built-in backbones, each registering itself on import (in any order).
from . import gnn, gnnsa, graph_transformer, message_passing, mlp, self_attention  # noqa: E402,F401,I001

__all__ = [
    "BACKBONES",
    "Backbone",
    "TokenSet",
    "backbone_class",
    "create_backbone",
    "list_backbones",
    "register_backbone",
]
