"""Numbers as the run records write them: the one home of :func:`finite_or_none`, used by the
training summary and by the studies' reports (core: imports nothing of lemurs)."""

from __future__ import annotations

import math
from typing import Any

from torch import Tensor


def finite_or_none(value: Any) -> float | None:
    """``value`` (a number or a one-element tensor) as a float for strict JSON: ``None`` when
    it is missing (``None``), NaN or infinite."""
    if value is None:
        return None
    value = float(value.item() if isinstance(value, Tensor) else value)
    return value if math.isfinite(value) else None
