"""User code by reference: ``FILE.py:NAME`` or ``package.module:NAME``, a class or factory made into an object."""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import os
import sys
from collections.abc import Callable

from rcbf.core.config import ConfigError, describe


def is_reference(text: object) -> bool:
    """Whether ``text`` names user code (``FILE.py:NAME`` or ``module:NAME``) rather than a registered name."""
    return isinstance(text, str) and ":" in text


def load_reference(ref: str, flag: str) -> object:
    """The object named by ``ref``: ``path/to/file.py:NAME`` (loaded from the file) or ``package.module:NAME``.

    Raises
    ------
    ConfigError
        A missing file, module or name, or an import that fails, as one line naming ``flag`` and ``ref``.
    """
    where, _, name = ref.rpartition(":")
    if not where or not name.isidentifier():
        raise ConfigError(f"{flag} {ref}: give FILE.py:NAME or package.module:NAME (NAME a class or factory)")
    if where.endswith(".py") or os.sep in where or "/" in where:
        path = os.path.abspath(where)
        if not os.path.isfile(path):
            raise ConfigError(f"{flag} {ref}: file {where} not found")
        # A module name per file, so two files with the same name do not collide.
        mod_name = "rcbf_user_" + hashlib.sha1(path.encode()).hexdigest()[:12]
        module = sys.modules.get(mod_name)
        if module is None:
            spec = importlib.util.spec_from_file_location(mod_name, path)
            if spec is None or spec.loader is None:
                raise ConfigError(f"{flag} {ref}: cannot load {where} as Python")
            module = importlib.util.module_from_spec(spec)
            sys.modules[mod_name] = module
            try:
                spec.loader.exec_module(module)
            except BaseException as ex:  # the user's module raised while importing (SyntaxError included)
                del sys.modules[mod_name]
                if isinstance(ex, KeyboardInterrupt):
                    raise
                raise ConfigError(f"{flag} {ref}: importing {where} failed ({describe(ex)})") from None
    else:
        try:
            module = importlib.import_module(where)
        except ModuleNotFoundError as ex:
            raise ConfigError(f"{flag} {ref}: module {where} not found ({describe(ex)})") from None
        except Exception as ex:
            raise ConfigError(f"{flag} {ref}: importing {where} failed ({describe(ex)})") from None
    try:
        return getattr(module, name)
    except AttributeError:
        raise ConfigError(f"{flag} {ref}: {where} has no {name}") from None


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
