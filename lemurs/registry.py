"""A small name → factory registry shared by backbones and tasks.

Names are matched case-insensitively and with ``-`` and ``_`` treated alike
(``Self-Attention`` == ``self_attention``). Unknown names raise
an error listing every valid name. Third-party packages register through an entry-point
group (for example ``lemurs.backbones``), loaded the first time the registry is read.
"""

from __future__ import annotations

from importlib.metadata import entry_points
from typing import Any, Callable, Generic, Iterator, TypeVar

T = TypeVar("T")


def normalise_name(name: str) -> str:
    """Fold case and ``-``/``_`` so that ``Time-Varying_Swapping`` == ``time_varying_swapping``."""
    if not isinstance(name, str):
        raise TypeError(f"a registry name must be a string, got {type(name).__name__}: {name!r}")
    return name.strip().lower().replace("-", "_")


class UnknownNameError(KeyError):
    """Raised for a name that is not registered; the message lists the valid names."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class Registry(Generic[T]):
    """Maps normalised names (and aliases) to factories.

    Args:
        kind: what is registered, used in error messages ("backbone", "task").
        entry_point_group: the ``importlib.metadata`` entry-point group scanned once for
            third-party registrations; each entry point's object is imported, and importing
            it is expected to call the registry's decorator (or the object is registered
            under the entry point's name if it is not registered yet).
    """

    def __init__(self, kind: str, entry_point_group: str | None = None) -> None:
        self.kind = kind
        self.entry_point_group = entry_point_group
        self._factories: dict[str, Callable[..., T]] = {}
        self._aliases: dict[str, str] = {}
        self._display: dict[str, str] = {}
        self._entry_points_loaded = entry_point_group is None

    @property
    def plural(self) -> str:
        """``kind`` in the plural, for messages ("backbones", "losses")."""
        return self.kind + ("es" if self.kind.endswith("s") else "s")

    # -- registration -------------------------------------------------------------
    def register(
        self, name: str | None = None, *, aliases: tuple[str, ...] | list[str] = ()
    ) -> Callable[[Callable[..., T]], Callable[..., T]]:
        """Decorator: ``@registry.register("name", aliases=("other",))``.

        A duplicate name or alias is an error (it would silently shadow another entry).
        """

        def decorator(factory: Callable[..., T]) -> Callable[..., T]:
            display = name if name is not None else getattr(factory, "__name__", None)
            if not display:
                raise ValueError(f"cannot infer a {self.kind} name for {factory!r}; pass one")
            key = normalise_name(display)
            for candidate in (key, *map(normalise_name, aliases)):
                if candidate in self._factories or candidate in self._aliases:
                    owner = self._aliases.get(candidate, candidate)
                    raise ValueError(
                        f"{self.kind} name {candidate!r} is already registered "
                        f"(by {self._display.get(owner, owner)!r}); choose another name"
                    )
            self._factories[key] = factory
            self._display[key] = display
            for alias in aliases:
                self._aliases[normalise_name(alias)] = key
            try:
                factory.registry_name = key  # type: ignore[attr-defined]
            except (AttributeError, TypeError):
                pass
            return factory

        return decorator

    def unregister(self, name: str) -> None:
        """Remove an entry and its aliases (for tests and interactive sessions)."""
        key = self.resolve(name)
        del self._factories[key]
        del self._display[key]
        for alias in [a for a, k in self._aliases.items() if k == key]:
            del self._aliases[alias]

    # -- lookup ---------------------------------------------------------------------
    def _load_entry_points(self) -> None:
        if self._entry_points_loaded:
            return
        self._entry_points_loaded = True
        for entry in entry_points(group=self.entry_point_group):
            before = set(self._factories)
            try:
                obj = entry.load()
            except Exception as error:  # a broken plugin must not hide the built-ins
                raise ImportError(
                    f"could not load {self.kind} plugin {entry.name!r} ({entry.value}) "
                    f"from entry-point group {self.entry_point_group!r}: {error}"
                ) from error
            if set(self._factories) == before and normalise_name(entry.name) not in self._factories:
                self.register(entry.name)(obj)

    def resolve(self, name: str) -> str:
        """Return the canonical key of ``name`` (an alias resolves to its target)."""
        self._load_entry_points()
        key = normalise_name(name)
        key = self._aliases.get(key, key)
        if key not in self._factories:
            raise UnknownNameError(
                f"unknown {self.kind} {name!r}; valid {self.plural}: {', '.join(self.names())}"
            )
        return key

    def get(self, name: str) -> Callable[..., T]:
        return self._factories[self.resolve(name)]

    def create(self, name: str, **kwargs: Any) -> T:
        return self.get(name)(**kwargs)

    def names(self) -> list[str]:
        """Sorted canonical names (aliases excluded)."""
        self._load_entry_points()
        return sorted(self._factories)

    def aliases(self) -> dict[str, str]:
        self._load_entry_points()
        return dict(self._aliases)

    def __contains__(self, name: object) -> bool:
        try:
            self.resolve(name)  # type: ignore[arg-type]
        except (UnknownNameError, TypeError):
            return False
        return True

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        return len(self.names())
