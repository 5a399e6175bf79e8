"""The backbone registry, in its own module so that registration never depends on import order.

Every backbone module imports :func:`register_backbone` from here (not from the package),
so it registers whichever module is imported first; ``lemurs.backbones`` imports every
built-in module explicitly.
"""

from __future__ import annotations

from typing import Any

from lemurs.registry import Registry

from .base import Backbone

__all__ = ["BACKBONES", "backbone_class", "create_backbone", "list_backbones", "register_backbone"]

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
