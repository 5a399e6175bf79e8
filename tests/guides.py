"""Reading a guide of ``docs/`` as its tests run it: its fenced code blocks, in order."""

from __future__ import annotations

import re
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1] / "docs"


def blocks(guide: str, language: str) -> list[str]:
    """The fenced code blocks of one language in ``docs/<guide>``, in order."""
    text = (DOCS / guide).read_text()
    return re.findall(rf"^```{language}\n(.*?)^```", text, flags=re.DOTALL | re.MULTILINE)
