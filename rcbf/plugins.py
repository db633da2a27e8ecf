"""User code by reference: ``FILE.py:NAME`` or ``package.module:NAME``, a class or factory made into an object.

Making the object (:func:`instantiate`) lives in :mod:`rcbf.core.factories`, which entry-point plug-ins share."""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import os
import sys

from rcbf.core.config import ConfigError, describe
from rcbf.core.factories import instantiate

__all__ = ["instantiate", "is_reference", "load_reference"]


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
