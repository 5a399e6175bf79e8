"""Atomic file writes: the one way every module replaces a file.

A file is written to a temporary file in the same folder, flushed, ``os.fsync``-ed and moved
over the target with ``os.replace``; the folder is then fsync-ed where the platform allows.
Readers see the old file or the new one, never half of either, and a failure while writing
(an exception from the payload's serialisation, a full disk) leaves the old file untouched
and no temporary file behind.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from pathlib import Path
from typing import IO, Any, Callable, Iterator


def _temporary_beside(path: Path, suffix: str = "") -> Path:
    """A new, empty, uniquely named file in ``path``'s folder (default permissions)."""
    while True:
        candidate = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp{suffix}")
        try:
            with open(candidate, "x"):
                return candidate
        except FileExistsError:
            continue


def _fsync_folder(folder: Path) -> None:
    """Make a rename in ``folder`` durable (a no-op where folders cannot be opened)."""
    try:
        descriptor = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        with contextlib.suppress(OSError):
            os.fsync(descriptor)
    finally:
        os.close(descriptor)


@contextlib.contextmanager
def _replacing(path: Path, suffix: str = "") -> Iterator[Path]:
    """A temporary file beside ``path`` that replaces it, fsync-ed, when the block ends.

    The one place of the temporary file, the fsync and the ``os.replace``: an exception inside
    the block removes the temporary file and leaves ``path`` as it was. The parent folder is
    created when missing.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = _temporary_beside(path, suffix)
    try:
        yield temporary
        with open(temporary, "rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(OSError):
            temporary.unlink()
        raise
    _fsync_folder(path.parent)


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", **open_options: Any) -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path`` that replaces ``path`` when the block ends.

    ``mode`` is ``"w"`` (text; ``open_options`` go to :func:`open`, e.g. ``newline=""``) or
    ``"wb"``. An exception inside the block removes the temporary file and leaves ``path``
    as it was. The parent folder is created when missing.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open writes whole files: mode must be 'w' or 'wb', got {mode!r}")
    if mode == "w":
        open_options.setdefault("encoding", "utf-8")
    with _replacing(Path(path)) as temporary, open(temporary, mode, **open_options) as handle:
        yield handle


def atomic_write_text(path: str | os.PathLike, text: str, *, newline: str | None = "") -> None:
    """Replace ``path`` with ``text`` (UTF-8) atomically. Line endings are written as given."""
    with atomic_open(path, "w", newline=newline) as handle:
        handle.write(text)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Replace ``path`` with ``data`` atomically."""
    with atomic_open(path, "wb") as handle:
        handle.write(data)


def atomic_write_with(path: str | os.PathLike, write: Callable[[Path], Any]) -> None:
    """Replace ``path`` with what ``write(temporary_path)`` writes there (for writers that
    take a file name, e.g. ``figure.savefig``); the temporary name keeps ``path``'s suffix."""
    path = Path(path)
    with _replacing(path, path.suffix) as temporary:
        write(temporary)


def atomic_torch_save(payload: Any, path: str | os.PathLike) -> None:
    """``torch.save(payload, path)`` atomically."""
    import torch

    with atomic_open(path, "wb") as handle:
        torch.save(payload, handle)


__all__ = ["atomic_open", "atomic_torch_save", "atomic_write_bytes", "atomic_write_text", "atomic_write_with"]
