"""``lemurs cache list | clear``: what the dataset cache holds, and removing it.

The cache (``$LEMURS_DATA_DIR`` or ``~/.cache/lemurs/datasets``, see :mod:`lemurs.data.dataset`) holds
one folder per generated dataset. ``list`` prints each with its task, team size, trajectories,
samples, seed, size and creation time, and the total. ``clear`` removes the entries matching
``--task`` / ``--robots`` / ``--variant`` / ``--seed``; removing every entry (no filter) needs
``--yes``. Only dataset folders are touched (those with a ``metadata.json`` or
``demonstrations.pt``, and leftovers of interrupted writes, ``.tmp-*`` / ``.old-*``); any
other file in the folder is left alone. Everything removed is regenerated on the next use.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from lemurs.data.dataset import DATA_FILE, METADATA_FILE, default_cache_dir
from lemurs.verb_parser import VerbParser, parse_or_exit_code

LEFTOVER_PREFIXES = (".tmp-", ".old-")


@dataclass
class CacheEntry:
    """One dataset folder of the cache (``config`` is empty for an unreadable or partial one)."""

    path: Path
    size: int
    config: dict[str, Any] = field(default_factory=dict)
    created: str | None = None
    complete: bool = True


def folder_size(path: Path) -> int:
    """Bytes of the files under ``path``."""
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file() and not p.is_symlink())


def format_size(size: float) -> str:
    """``287.4 MB``-style sizes (powers of 1000)."""
    for unit in ("B", "kB", "MB", "GB"):
        if size < 1000 or unit == "GB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1000
    raise AssertionError("unreachable")


def cache_entries(cache_dir: str | os.PathLike | None = None) -> list[CacheEntry]:
    """The dataset folders under ``cache_dir`` (default :func:`lemurs.data.dataset.default_cache_dir`), by task,
    team size (as a number: 4, 8, 16, 32), variant and name."""
    root = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    if not root.is_dir():
        return []
    entries = []
    for path in sorted(root.iterdir()):
        if not path.is_dir() or path.is_symlink():
            continue
        leftover = path.name.startswith(LEFTOVER_PREFIXES)
        if not leftover and not ((path / METADATA_FILE).is_file() or (path / DATA_FILE).is_file()):
            continue  # not a dataset folder: never touched
        config: dict[str, Any] = {}
        created = None
        try:
            metadata = json.loads((path / METADATA_FILE).read_text())
            config, created = dict(metadata.get("config") or {}), metadata.get("created")
        except (OSError, ValueError):
            pass
        entries.append(CacheEntry(path, folder_size(path), config, created, complete=bool(config) and not leftover))
    return sorted(entries, key=_order)


def _order(entry: CacheEntry) -> tuple[str, int, str, str]:
    robots = entry.config.get("robots")
    size = robots if isinstance(robots, int) and not isinstance(robots, bool) else -1
    return (str(entry.config.get("task", "")), size, str(entry.config.get("variant", "")), entry.path.name)


def matching(entries: Sequence[CacheEntry], **filters: Any) -> list[CacheEntry]:
    """The complete entries whose config has every given (non-``None``) filter value."""
    wanted = {key: value for key, value in filters.items() if value is not None}
    return [e for e in entries if e.complete and all(e.config.get(key) == value for key, value in wanted.items())]


def usage_line(entry: str | os.PathLike, cache_dir: str | os.PathLike | None = None) -> str:
    """``dataset cache: ENTRY (12.8 MB); ROOT holds 3 datasets, 287.1 MB (lemurs cache list | clear)``."""
    entry = Path(entry)
    root = Path(cache_dir).expanduser() if cache_dir is not None else entry.parent
    entries = cache_entries(root)
    total = sum(e.size for e in entries)
    size = folder_size(entry) if entry.is_dir() else 0
    count = len(entries)
    return (
        f"dataset cache: {entry} ({format_size(size)}); {root} holds {count} dataset{'s' if count != 1 else ''}, "
        f"{format_size(total)} (see 'lemurs cache list', 'lemurs cache clear')"
    )


# ---------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------


def build_parser() -> VerbParser:
    """The parser of ``lemurs cache``: the actions ``list`` and ``clear``."""
    parser = VerbParser(prog="lemurs cache", description="List or clear the dataset cache.")
    listing = VerbParser(prog="lemurs cache list", description="each cached dataset with its size, and the total")
    clearing = VerbParser(prog="lemurs cache clear", description="remove cached datasets (all of them needs --yes)")
    for sub in (listing, clearing):
        sub.add_argument("--dir", default=None, help="cache folder (default $LEMURS_DATA_DIR or ~/.cache/lemurs/datasets)")
    clearing.add_argument("--task", default=None, help="only datasets of this task")
    clearing.add_argument("--robots", type=int, default=None, help="only datasets of this team size")
    clearing.add_argument("--variant", default=None, help="only datasets of this expert variant")
    clearing.add_argument("--seed", type=int, default=None, help="only datasets of this seed")
    clearing.add_argument("--yes", action="store_true", help="confirm removing every dataset (no filter)")
    actions = parser.add_subcommands(required=False, dest="action", metavar="list|clear")
    actions.add_subcommand("list", listing, help="each cached dataset with its size, and the total")
    actions.add_subcommand("clear", clearing, help="remove cached datasets (all of them needs --yes)")
    return parser


def _describe(entry: CacheEntry) -> str:
    config = entry.config
    if not entry.complete:
        return f"{format_size(entry.size):>9}  (incomplete or unreadable)  {entry.path.name}"
    what = f"{config.get('task')} n={config.get('robots')} {config.get('variant')}"
    shape = f"{config.get('trajectories')} traj x {config.get('samples')} samples, seed {config.get('seed')}"
    return f"{format_size(entry.size):>9}  {what:<34} {shape:<32} {entry.created or ''}"


def main(argv: Sequence[str] | None = None) -> int:
    """``lemurs cache``: 0 done, 2 bad input (one-line error)."""
    parser = build_parser()
    parsed, code = parse_or_exit_code(parser, argv)
    if code is not None:
        return code
    if parsed.action is None:
        parser.print_help()
        return 2
    args = parsed[parsed.action]
    root = Path(args.dir).expanduser() if args.dir else default_cache_dir()
    entries = cache_entries(root)
    total = sum(entry.size for entry in entries)
    if parsed.action == "list":
        for entry in entries:
            print(_describe(entry))
        print(f"{root}: {len(entries)} dataset folder{'s' if len(entries) != 1 else ''}, {format_size(total)}")
        return 0
    filters = {"task": args.task, "robots": args.robots, "variant": args.variant, "seed": args.seed}
    if args.task is not None:
        from lemurs.registry import UnknownNameError
        from lemurs.tasks import TASKS

        try:
            filters["task"] = TASKS.resolve(args.task)
        except UnknownNameError as error:
            print(f"lemurs cache clear: error: {error}", file=sys.stderr)
            return 2
    if all(value is None for value in filters.values()):
        if not args.yes:
            print(
                f"lemurs cache clear: error: this removes all {len(entries)} dataset folders ({format_size(total)}) "
                f"in {root}; add --yes to confirm, or narrow it with --task, --robots, --variant or --seed",
                file=sys.stderr,
            )
            return 2
        chosen = entries
    else:
        chosen = matching(entries, **filters)
    for entry in chosen:
        shutil.rmtree(entry.path)
    freed = sum(entry.size for entry in chosen)
    print(f"removed {len(chosen)} dataset folder{'s' if len(chosen) != 1 else ''} ({format_size(freed)}) from {root}")
    return 0
