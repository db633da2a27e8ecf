"""rcbf.core.registry: names to entries, in order, with one-line errors that list what is allowed.

(Entry points of installed packages: tests/test_entry_points.py.)
"""

from __future__ import annotations

import pytest

from rcbf.backends import BACKENDS
from rcbf.core.config import ConfigError
from rcbf.core.controllers import CONTROLLERS
from rcbf.core.filters import FILTERS
from rcbf.core.registry import Registry
from rcbf.parts.remedies import REMEDIES


def fruit() -> Registry:
    reg: Registry = Registry("fruit", "--fruit")
    reg.register("apple", 1, "a red one")
    reg.register("pear", 2)
    return reg


def test_entries_in_registration_order():
    reg = fruit()
    assert list(reg) == ["apple", "pear"] and reg.names() == ("apple", "pear") and len(reg) == 2
    assert reg.lookup("pear") == 2 and reg["apple"] == 1 and "apple" in reg and "plum" not in reg
    assert reg.help("apple") == "a red one" and reg.help("pear") == "" and reg.help("plum") == ""
    assert dict(reg.items()) == {"apple": 1, "pear": 2} and reg.get("plum") is None


def test_register_returns_the_entry():
    reg = fruit()
    marker = object()
    assert reg.register("plum", marker) is marker and reg.lookup("plum") is marker


@pytest.mark.parametrize("bad", ["", "two words", "mod:Name", "tab\there"])
def test_bad_names_are_refused(bad):
    with pytest.raises(ValueError, match="fruit name"):
        fruit().register(bad, 3)


def test_a_name_is_registered_once():
    reg = fruit()
    with pytest.raises(ValueError, match="'apple' is already registered"):
        reg.register("apple", 3)
    assert reg.lookup("apple") == 1


@pytest.mark.parametrize("name", ["plum", None, 3, ["apple"]])
def test_unknown_names_are_one_line_config_errors_listing_the_names(name):
    with pytest.raises(ConfigError) as info:
        fruit().lookup(name)
    message = str(info.value)
    assert message.startswith("--fruit must be one of apple, pear (got ") and "\n" not in message


def test_the_nearest_name_is_suggested_and_only_when_near():
    reg = fruit()
    with pytest.raises(ConfigError, match=r"\(got 'Aple'\); did you mean apple\?$"):
        reg.lookup("Aple")
    with pytest.raises(ConfigError) as info:
        reg.lookup("banana")
    assert "did you mean" not in str(info.value)


def test_aliases_and_forms_are_listed_and_a_file_without_name_gets_the_form():
    reg: Registry = Registry("fruit", "--fruit", aliases={"pomme": "apple"}, forms="FILE.py:NAME")
    reg.register("apple", 1)
    with pytest.raises(ConfigError) as info:
        reg.lookup("basket.py")
    assert str(info.value) == ("--fruit must be one of apple, pomme, or FILE.py:NAME (got 'basket.py'); "
                               "name the class or factory in the file: basket.py:NAME")
    # Without user-code forms a .py name is just an unknown name.
    with pytest.raises(ConfigError) as info:
        fruit().lookup("basket.py")
    assert "basket.py:NAME" not in str(info.value)


def test_a_registry_without_a_group_has_no_plugins():
    reg = fruit()
    assert reg.group is None and reg._entry_points() == {}


def test_the_built_in_registries():
    # The names the command line, scenario files and the builder read (DESIGN: the command-line contract).
    assert CONTROLLERS.names()[:2] == ("pd", "rc")
    assert FILTERS.names()[:3] == ("none", "cbf", "sampled-cbf")
    assert BACKENDS.names()[:2] == ("linear", "mujoco")
    assert "margin" in REMEDIES
    assert (CONTROLLERS.group, FILTERS.group) == ("rcbf.controllers", "rcbf.filters")
    assert {"pd-cbf", "rc-cbf"} <= set(CONTROLLERS.aliases)
