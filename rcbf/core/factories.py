"""A controller or filter made from what a user gives: a class, a factory (of nothing or of the run's context), or
an instance; shared by user code by reference (:mod:`rcbf.plugins`) and entry-point plug-ins (the registries)."""

from __future__ import annotations

import inspect
from collections.abc import Callable

from rcbf.core.config import ConfigError, describe


def _takes_context(factory: Callable) -> bool:
    """Whether ``factory`` is called with one argument (the context) rather than none."""
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):
        return False
    required = [p for p in sig.parameters.values()
                if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) and p.default is p.empty]
    if len(required) > 1:
        raise TypeError(f"takes {len(required)} required arguments; it must take none or one (the context)")
    return len(required) == 1 or any(p.kind == p.VAR_POSITIONAL for p in sig.parameters.values())


def instantiate(obj: object, context: object, flag: str, label: str, method: str) -> object:
    """An object with a callable ``method``: ``obj`` itself, or what calling it (with ``context`` if it takes one)
    returns.

    Raises
    ------
    ConfigError
        When there is no such method, or the factory cannot be called as described, naming ``flag`` and ``label``.
    """
    if not isinstance(obj, type) and callable(getattr(obj, method, None)):
        return obj
    if not callable(obj):
        raise ConfigError(f"{flag} {label}: {type(obj).__name__} is neither a class nor a factory with {method}()")
    try:
        made = obj(context) if _takes_context(obj) else obj()
    except TypeError as ex:
        raise ConfigError(f"{flag} {label}: cannot be called with no argument or the context ({describe(ex)})") \
            from None
    except ConfigError:
        raise
    except Exception as ex:
        raise ConfigError(f"{flag} {label}: building it raised {describe(ex)}") from None
    if not callable(getattr(made, method, None)):
        raise ConfigError(f"{flag} {label}: the object it makes ({type(made).__name__}) has no {method}() method")
    return made


def made_with_context(flag: str, method: str) -> Callable[[str, object], Callable[[object], object]]:
    """A registry adapter: the object an entry point loads (class, factory or instance) as a factory of the
    context, made as ``instantiate`` makes user code (so ``NAME = pkg.mod:OBJ`` works as ``pkg.mod:OBJ`` does)."""

    def adapt(name: str, obj: object) -> Callable[[object], object]:
        if not callable(obj) and not callable(getattr(obj, method, None)):
            raise ConfigError(f"{flag} {name}: {type(obj).__name__} is neither a class nor a factory with {method}()")

        def factory(context: object) -> object:
            return instantiate(obj, context, flag, name, method)

        factory.__doc__ = getattr(obj, "__doc__", None)
        return factory

    return adapt


__all__ = ["instantiate", "made_with_context"]
