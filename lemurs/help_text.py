"""Help texts as plain text: the reStructuredText markup of docstrings turned into words.

Option help of ``lemurs fit`` and the descriptions of ``lemurs bench SUITE`` come from
docstrings, written for a documentation build (````0````, ``:func:`~lemurs.x.f```,
``:class:`~lemurs.head.PortHamiltonianPolicy```). :func:`plain_text` turns them into what a
terminal shows: ``0``, ``f()``, ``PortHamiltonianPolicy``; :func:`fill_paragraphs` wraps a
description keeping its paragraphs and bullet items; :func:`first_sentence` is the first
sentence of a long help.
"""

from __future__ import annotations

import re
import textwrap

__all__ = ["fill_paragraphs", "first_sentence", "plain_text"]

# :role:`title <target>` or :role:`~dotted.target` (Sphinx cross-references, also :py:func:)
_ROLE = re.compile(r":(?:py:)?([a-z]+):`(~?)([^`<]*?)\s*(?:<([^>`]*)>)?`")
# `text <https://...>`_ (a hyperlink)
_LINK = re.compile(r"`([^`<]+?)\s*<([^>`]+)>`__?")
_LITERAL = re.compile(r"``(.+?)``", re.DOTALL)
_INTERPRETED = re.compile(r"(?<![`\w])`([^`]+?)`(?![`\w])")
_CALLABLE_ROLES = {"func", "meth"}
_SENTENCE_END = re.compile(r"(?<=[.!?])\s+(?=[A-Z(\"'])")
_ABBREVIATIONS = ("e.g.", "i.e.", "ie.", "etc.", "vs.", "cf.")


def _role(match: re.Match[str]) -> str:
    role, short, target, explicit = match.groups()
    if explicit is not None and target:  # :role:`title <target>`: the title
        return target
    name = (explicit or target).strip()
    if short:
        name = name.rsplit(".", 1)[-1]
    if role in _CALLABLE_ROLES and not name.endswith(")"):
        name += "()"
    return name


def plain_text(text: str) -> str:
    """``text`` without reStructuredText markup.

    ````x```` and ```x``` become ``x``; ``:func:`a.f``` becomes ``a.f()`` and
    ``:func:`~a.f``` ``f()`` (``:meth:`` alike); ``:class:``, ``:mod:``, ``:data:``,
    ``:attr:`` and any other role become their target (after ``~``: its last name);
    ```title <url>`_`` becomes ``title (url)``; a trailing ``::`` becomes ``:``.
    """
    if not text:
        return text
    text = _ROLE.sub(_role, text)
    text = _LINK.sub(r"\1 (\2)", text)
    text = _LITERAL.sub(r"\1", text)
    text = _INTERPRETED.sub(r"\1", text)
    return re.sub(r"(?<=\S)::(?=\s|$)", ":", text)


def first_sentence(text: str) -> str:
    """The first sentence of ``text`` (all of it when it is one sentence)."""
    text = " ".join(text.split())
    for match in _SENTENCE_END.finditer(text):
        head = text[: match.start()]
        if head.lower().endswith(_ABBREVIATIONS) or head.count("(") > head.count(")"):
            continue
        return head
    return text


def fill_paragraphs(text: str, width: int, indent: str = "") -> str:
    """``text`` wrapped to ``width``: paragraphs stay apart, bullet items (``- ``, ``* ``)
    start their own lines, indented blocks (a docstring's literal blocks) are kept as they are."""
    text = textwrap.dedent(plain_text(text)).strip("\n")
    blocks: list[str] = []
    for paragraph in re.split(r"\n\s*\n", text):
        lines = paragraph.splitlines()
        if lines and all(line.startswith((" ", "\t")) for line in lines if line.strip()):
            blocks.append("\n".join(indent + line.rstrip() for line in lines))
            continue
        items: list[list[str]] = []
        for line in lines:
            stripped = line.strip()
            if not items or re.match(r"[-*•] ", stripped):
                items.append([stripped])
            else:
                items[-1].append(stripped)
        filled = []
        for item in items:
            words = " ".join(item)
            bullet = re.match(r"[-*•] ", words)
            hang = "  " if bullet else ""
            filled.append(textwrap.fill(words, width, initial_indent=indent, subsequent_indent=indent + hang))
        blocks.append("\n".join(filled))
    return "\n\n".join(block for block in blocks if block.strip())
