"""One registry per extension point (controllers, filters, backends, effects, remedies): names to factories."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from typing import Generic, TypeVar

from rcbf.core.config import ConfigError

T = TypeVar("T")


class Registry(Mapping[str, T], Generic[T]):
    """Named entries of one kind, in registration order; everything that lists or looks up that kind reads it.

    Parameters
    ----------
    kind : what the entries are, for messages (e.g. ``"controller"``).
    flag : the command-line flag that names an entry, for one-line errors (e.g. ``"--controller"``).
    """

    def __init__(self, kind: str, flag: str) -> None:
        self.kind, self.flag = kind, flag
        self._entries: dict[str, T] = {}
        self._help: dict[str, str] = {}

    def register(self, name: str, entry: T, help: str = "") -> T:
        """Add ``entry`` under ``name`` (a name may be registered once) and return it."""
        if not name or any(c.isspace() for c in name) or ":" in name:
            raise ValueError(f"{self.kind} name must be a non-empty word without ':' (got {name!r})")
        if name in self._entries:
            raise ValueError(f"{self.kind} {name!r} is already registered")
        self._entries[name] = entry
        self._help[name] = help
        return entry

    def lookup(self, name: str) -> T:
        """The entry named ``name``; a :class:`ConfigError` naming the flag and the allowed names otherwise."""
        try:
            return self._entries[name]
        except (KeyError, TypeError):
            raise ConfigError(f"{self.flag} must be one of {', '.join(self._entries)} (got {name!r})") from None

    def help(self, name: str) -> str:
        return self._help.get(name, "")

    def names(self) -> tuple[str, ...]:
        return tuple(self._entries)

    def __getitem__(self, name: str) -> T:
        return self._entries[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)


Factory = Callable[..., T]
