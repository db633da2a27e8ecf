"""One registry per extension point (controllers, filters, backends, effects, remedies): names to factories.

Installed packages add entries through entry points (``importlib.metadata``): a registry with a ``group`` lists
the group's names with its own (read from the packages' metadata, nothing imported) and loads an entry point the
first time its name is looked up.
"""

from __future__ import annotations

import difflib
import importlib.metadata
from collections.abc import Callable, Iterator, Mapping
from types import ModuleType
from typing import Generic, TypeVar

from rcbf.core.config import ConfigError, describe

T = TypeVar("T")

# The entry-point group of each kind of plug-in an installed package can provide.
CONTROLLER_GROUP = "rcbf.controllers"
FILTER_GROUP = "rcbf.filters"
EFFECT_GROUP = "rcbf.effects"

# How a loaded entry point becomes an entry: adapt(name, loaded object) -> entry (the object itself by default).
Adapter = Callable[[str, object], object]


class Registry(Mapping[str, T], Generic[T]):
    """Named entries of one kind, in registration order; everything that lists or looks up that kind reads it.

    Parameters
    ----------
    kind : what the entries are, for messages (e.g. ``"controller"``).
    flag : the command-line flag that names an entry, for one-line errors (e.g. ``"--controller"``).
    group : the entry-point group installed packages register under (e.g. ``"rcbf.controllers"``); None: none.
        An entry point ``NAME = package.module:OBJECT`` adds ``NAME`` (after the names registered in code);
        ``NAME = package.module`` (no object) names a module whose import registers ``NAME`` itself.
    adapt : turns a loaded entry-point object into an entry (e.g. a class into a factory of the context);
        None: the object is the entry, as ``register`` takes it.
    aliases : further names the flag takes (listed in messages, e.g. ``pd-cbf``).
    forms : the other forms the flag takes, for messages (e.g. ``"FILE.py:NAME or package.module:NAME"``).
    """

    def __init__(self, kind: str, flag: str, group: str | None = None, adapt: Adapter | None = None,
                 aliases: Mapping[str, object] | tuple[str, ...] = (), forms: str = "") -> None:
        self.kind, self.flag, self.group = kind, flag, group
        self.adapt, self.aliases, self.forms = adapt, aliases, forms
        self._entries: dict[str, T] = {}
        self._help: dict[str, str] = {}
        self._plugins: dict[str, importlib.metadata.EntryPoint] | None = None  # read on first use

    # --- entries -------------------------------------------------------------------------------------------------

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
            return self[name]
        except (KeyError, TypeError):
            raise ConfigError(self.unknown_message(name)) from None

    def unknown_message(self, name: object) -> str:
        """One line for an unknown ``name``: every name the flag takes, its other forms, and the nearest name."""
        names = [*self.names(), *(a for a in self.aliases if a not in self._entries)]
        allowed = ", ".join(names) + (f", or {self.forms}" if self.forms else "")
        message = f"{self.flag} must be one of {allowed} (got {name!r})"
        if isinstance(name, str):
            if self.forms and name.endswith(".py"):
                return message + f"; name the class or factory in the file: {name}:NAME"
            by_lower = {n.lower(): n for n in names}
            close = difflib.get_close_matches(name.lower(), list(by_lower), n=1, cutoff=0.6)
            if close:
                return message + f"; did you mean {by_lower[close[0]]}?"
        return message

    def help(self, name: str) -> str:
        return self._help.get(name, "")

    def names(self) -> tuple[str, ...]:
        """Every name: those registered in code, then those of installed packages' entry points."""
        return (*self._entries, *(n for n in self._entry_points() if n not in self._entries))

    def __getitem__(self, name: str) -> T:
        try:
            return self._entries[name]
        except KeyError:
            ep = self._entry_points().get(name)
            if ep is None:
                raise
        return self._load(name, ep)

    def __contains__(self, name: object) -> bool:
        return name in self._entries or (isinstance(name, str) and name in self._entry_points())

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        return len(self.names())

    # --- entry points --------------------------------------------------------------------------------------------

    def _entry_points(self) -> dict[str, importlib.metadata.EntryPoint]:
        """The group's entry points by name (from the installed packages' metadata, read once)."""
        if self._plugins is None:
            found = importlib.metadata.entry_points(group=self.group) if self.group else ()
            plugins: dict[str, importlib.metadata.EntryPoint] = {}
            for ep in found:
                plugins.setdefault(ep.name, ep)  # the first distribution on the path wins, as for imports
            self._plugins = plugins
        return self._plugins

    def refresh(self) -> None:
        """Read the entry points again on next use (after installing a package in this process)."""
        self._plugins = None

    def _load(self, name: str, ep: importlib.metadata.EntryPoint) -> T:
        """Import entry point ``ep`` and register what it names under ``name``; one-line errors."""
        where = f"{self.flag} {name} (entry point {ep.value} in group {self.group})"
        try:
            obj = ep.load()
        except Exception as ex:
            raise ConfigError(f"{where}: loading it failed ({describe(ex)})") from None
        if name in self._entries:  # a module that registered the name on import
            return self._entries[name]
        if isinstance(obj, ModuleType):
            raise ConfigError(f"{where}: importing {ep.value} did not register {name}; name an object "
                              f"({ep.value}:OBJECT) or call the register function on import")
        try:
            entry = self.adapt(name, obj) if self.adapt else obj
        except ConfigError:
            raise
        except Exception as ex:
            raise ConfigError(f"{where}: {describe(ex)}") from None
        doc = (getattr(obj, "__doc__", None) or "").strip().splitlines()
        return self.register(name, entry, doc[0] if doc else f"from {ep.value}")  # type: ignore[arg-type]


Factory = Callable[..., T]
