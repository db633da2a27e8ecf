"""Scenario files: the TOML format of a robustness sweep, its validation and its expansion into cases.

Scenario format (TOML, read with :mod:`tomllib`)::

    [sweep]
    name = "robustness"              # label for the progress bar and the summary (default: the file's stem)
    backend = "mujoco"               # mujoco (default) or linear
    reference = "paper"              # any rcbf reference kind except csv (default paper)
    disturbance = "paper"            # none or paper (default paper)
    duration_s = 20.0                # simulated time of each case, s (default 20)
    physics_dt_s = 1e-4              # optional MuJoCo timestep, s (default: run_case's, 1e-4)
    controllers = ["pd", "pd-cbf", "rc", "rc-cbf"]   # default: all four
    remedies = ["none"]              # optional; every case is run with every remedy (names: rcbf.robustness.remedies)
    seeds = [0]                      # optional; every case is run with every seed (noise realisations)

    [[grid]]                         # one block = the full factorial over the listed effects' values
    effects = { delay_samples = [1, 2, 3] }
    [[grid]]
    effects = { encoder_cpr = [4096], velocity = ["diff", "filtered"] }
    controllers = ["rc-cbf"]         # optional per block: overrides [sweep] controllers / remedies / seeds

    [[random]]                       # n seeded random effect sets
    n = 20
    seed = 1
    effects = { noise_rad = [0.0, 0.002], K_scale = [0.8, 1.2], velocity = ["diff", "observer"] }

Values are checked with :func:`rcbf.robustness.effects.parse_effect`. In a grid, each listed value is one level; the
string ``"default"`` stands for the effect's default in :data:`rcbf.robustness.effects.EFFECTS`. In a random block a
numeric ``[lo, hi]`` is drawn uniformly (whole numbers for integer effects, both ends included) and a list of
strings is a uniform choice. Effects set to their neutral value are dropped, so e.g. ``velocity = "true"`` is
the nominal case. The nominal case (no effects) is always included once per controller x remedy (with the
first seed). Each effect set is crossed with every controller, remedy and seed of its block. Every case gets a
``case_id``: the first 12 hex digits of a SHA-1 of its content, so the same case has the same id in every
expansion; duplicate cases are removed.

A file that cannot be read or is not valid is a :class:`rcbf.core.config.ConfigError` with a one-line message
naming the file and, for a bad entry, the offending key and what is allowed.
:mod:`rcbf.robustness.sweep` runs the cases.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import tomllib
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from rcbf.core.config import CONTROLLERS, DISTURBANCES, REFERENCES, ConfigError
from rcbf.robustness.effects import EFFECTS, parse_effect

BACKENDS = ("mujoco", "linear")
SWEEP_KEYS = ("name", "backend", "reference", "disturbance", "duration_s", "physics_dt_s", "controllers",
              "remedies", "seeds")
BLOCK_OVERRIDES = ("controllers", "remedies", "seeds")
GRID_KEYS = ("effects", *BLOCK_OVERRIDES)
RANDOM_KEYS = ("n", "seed", "effects", *BLOCK_OVERRIDES)
CASE_ID_DIGITS = 12  # 48 bits: collisions are negligible for sweeps of thousands of cases


def _remedies() -> tuple[str, ...]:
    """The remedy names known now (read at run time: the list grows)."""
    from rcbf.robustness import remedies

    return tuple(remedies.REMEDIES)


def case_id(case: dict) -> str:
    """A short stable hash of a case's content (everything but ``case_id``).

    Parameters
    ----------
    case : dict
        A case as produced by :func:`expand`.

    Returns
    -------
    str
        ``CASE_ID_DIGITS`` hex digits.
    """
    content = {k: v for k, v in case.items() if k != "case_id"}
    content["effects"] = sorted(content.get("effects", {}).items())
    text = json.dumps(content, sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:CASE_ID_DIGITS]


def _fail(path: Path, where: str, message: str) -> ConfigError:
    return ConfigError(f"{path}: {where}: {message}")


def _check_keys(path: Path, where: str, table: object, allowed: Iterable[str]) -> dict:
    if not isinstance(table, dict):
        raise _fail(path, where, "must be a table")
    allowed = tuple(allowed)
    for key in table:
        if key not in allowed:
            raise _fail(path, where, f"unknown key {key!r}; allowed: {', '.join(allowed)}")
    return table


def _name_list(path: Path, where: str, value: object, allowed: tuple) -> list:
    if not isinstance(value, list) or not value:
        raise _fail(path, where, f"must be a non-empty list of {', '.join(map(str, allowed))}")
    for item in value:
        if item not in allowed or isinstance(item, bool):
            raise _fail(path, where, f"{item!r} is not one of {', '.join(map(str, allowed))}")
    return list(dict.fromkeys(value))


def _seed_list(path: Path, where: str, value: object) -> list[int]:
    if (not isinstance(value, list) or not value
            or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in value)):
        raise _fail(path, where, "must be a non-empty list of whole numbers >= 0")
    return list(dict.fromkeys(value))


def _effect_value(path: Path, where: str, name: str, value: object) -> object:
    """Check one effect value (``"default"`` resolves to the registry's default) and return it typed."""
    if name not in EFFECTS:
        raise _fail(path, where, f"unknown effect {name!r}; allowed: {', '.join(EFFECTS)}")
    if value == "default":
        value = EFFECTS[name].default
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise _fail(path, where, f"{name} value {value!r} must be a number or a string")
    try:
        return parse_effect(f"{name}={value}")[1]
    except ConfigError as ex:
        raise _fail(path, where, str(ex).removeprefix("--effect ")) from None


def _grid_sets(path: Path, where: str, effects: object) -> list[dict]:
    if not isinstance(effects, dict) or not effects:
        raise _fail(path, f"{where}.effects", "must be a non-empty table of effect = [values]")
    levels = []
    for name, values in effects.items():
        key = f"{where}.effects.{name}"
        if not isinstance(values, list) or not values:
            raise _fail(path, key, "must be a non-empty list of values")
        levels.append([(name, _effect_value(path, key, name, v)) for v in values])
    return [dict(combo) for combo in itertools.product(*levels)]


def _random_sets(path: Path, where: str, block: dict) -> list[dict]:
    n, seed, effects = block.get("n"), block.get("seed", 0), block.get("effects")
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise _fail(path, f"{where}.n", f"must be a whole number >= 1 (got {n!r})")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise _fail(path, f"{where}.seed", f"must be a whole number >= 0 (got {seed!r})")
    if not isinstance(effects, dict) or not effects:
        raise _fail(path, f"{where}.effects", "must be a non-empty table of effect = [lo, hi] or [choices]")
    draws: list[Callable[[np.random.Generator], object]] = []
    for name, spec in effects.items():
        key = f"{where}.effects.{name}"
        if not isinstance(spec, list) or not spec:
            raise _fail(path, key, "must be [lo, hi] (numbers) or a list of strings to choose from")
        if all(isinstance(v, str) for v in spec):
            choices = [_effect_value(path, key, name, v) for v in spec]
            draws.append(lambda rng, c=choices: c[int(rng.integers(len(c)))])
            continue
        if len(spec) != 2 or any(isinstance(v, (bool, str)) for v in spec):
            raise _fail(path, key, f"numeric ranges are [lo, hi] (got {spec!r})")
        lo, hi = (_effect_value(path, key, name, v) for v in spec)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise _fail(path, key, f"needs finite lo <= hi (got {spec!r})")
        if EFFECTS[name].kind is int:
            draws.append(lambda rng, a=lo, b=hi: int(rng.integers(a, b + 1)))
        else:
            draws.append(lambda rng, a=lo, b=hi: float(rng.uniform(a, b)))
    rng = np.random.default_rng(seed)
    names = list(effects)
    return [{name: draw(rng) for name, draw in zip(names, draws, strict=True)} for _ in range(n)]


def _drop_neutral(effects: dict) -> dict:
    return {k: v for k, v in effects.items() if v != EFFECTS[k].neutral}


def load_scenario(path: str | os.PathLike) -> tuple[dict, list[tuple[dict, list, list, list]]]:
    """Parse and validate a scenario file.

    Returns
    -------
    (settings, blocks)
        settings: the checked ``[sweep]`` table with defaults filled in; blocks: one
        (effects, controllers, remedies, seeds) per effect set, in file order.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except OSError as ex:
        raise ConfigError(f"sweep FILE {path}: cannot read ({ex.strerror})") from None
    except tomllib.TOMLDecodeError as ex:
        raise ConfigError(f"{path}: not valid TOML: {ex}") from None
    _check_keys(path, "top level", doc, ("sweep", "grid", "random"))
    sw = _check_keys(path, "[sweep]", doc.get("sweep", {}), SWEEP_KEYS)
    remedies = _remedies()
    settings = {
        "name": sw.get("name", path.stem),
        "backend": sw.get("backend", "mujoco"),
        "reference": sw.get("reference", "paper"),
        "disturbance": sw.get("disturbance", "paper"),
        "duration_s": sw.get("duration_s", 20.0),
    }
    if not isinstance(settings["name"], str):
        raise _fail(path, "[sweep].name", "must be a string")
    for key, allowed in (("backend", BACKENDS), ("reference", tuple(r for r in REFERENCES if r != "csv")),
                         ("disturbance", DISTURBANCES)):
        if settings[key] not in allowed:
            raise _fail(path, f"[sweep].{key}",
                        f"must be one of {', '.join(allowed)} (got {settings[key]!r})")
    for key in ("duration_s", "physics_dt_s"):
        if key in sw:
            v = sw[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise _fail(path, f"[sweep].{key}", f"must be a finite number > 0 s (got {v!r})")
            settings[key] = float(v)
    default = {
        "controllers": _name_list(path, "[sweep].controllers", sw.get("controllers", list(CONTROLLERS)),
                                  CONTROLLERS),
        "remedies": _name_list(path, "[sweep].remedies", sw.get("remedies", ["none"]), remedies),
        "seeds": _seed_list(path, "[sweep].seeds", sw.get("seeds", [0])),
    }
    blocks = [({}, default["controllers"], default["remedies"], default["seeds"][:1])]
    for kind, keys in (("grid", GRID_KEYS), ("random", RANDOM_KEYS)):
        tables = doc.get(kind, [])
        if not isinstance(tables, list):
            raise _fail(path, kind, f"must be written [[{kind}]] (an array of tables)")
        for i, block in enumerate(tables):
            where = f"[[{kind}]] #{i + 1}"
            _check_keys(path, where, block, keys)
            ctrls = _name_list(path, f"{where}.controllers", block["controllers"], CONTROLLERS) \
                if "controllers" in block else default["controllers"]
            rems = _name_list(path, f"{where}.remedies", block["remedies"], remedies) \
                if "remedies" in block else default["remedies"]
            seeds = _seed_list(path, f"{where}.seeds", block["seeds"]) \
                if "seeds" in block else default["seeds"]
            sets = _grid_sets(path, where, block.get("effects")) if kind == "grid" \
                else _random_sets(path, where, block)
            for effects in sets:
                effects = _drop_neutral(effects)
                if settings["backend"] != "mujoco":
                    for name in effects:
                        if EFFECTS[name].where == "mujoco":
                            raise _fail(path, f"{where}.effects.{name}",
                                        "acts on the multibody model; it needs backend = \"mujoco\"")
                blocks.append((effects, ctrls, rems, seeds))
    return settings, blocks


def expand(path: str | os.PathLike) -> list[dict]:
    """Expand a scenario file into cases for :func:`rcbf.robustness.cases.run_case`, each with a stable ``case_id``.

    Parameters
    ----------
    path : str or PathLike
        The scenario TOML file (format in this module's docstring).

    Returns
    -------
    list of dict
        Cases in file order, duplicates removed.

    Raises
    ------
    ConfigError
        One line naming the file, the offending key and what is allowed.
    """
    return expand_settings(path)[1]


def expand_settings(path: str | os.PathLike) -> tuple[dict, list[dict]]:
    """The checked ``[sweep]`` settings and the cases of a scenario file (see :func:`expand`)."""
    settings, blocks = load_scenario(path)
    common = {k: settings[k] for k in ("backend", "reference", "disturbance", "duration_s", "physics_dt_s")
              if k in settings}
    cases: dict[str, dict] = {}
    for effects, ctrls, rems, seeds in blocks:
        for controller, remedy, seed in itertools.product(ctrls, rems, seeds):
            case = {"controller": controller, "effects": dict(sorted(effects.items())), "remedy": remedy,
                    "seed": seed, **common}
            cid = case_id(case)
            cases.setdefault(cid, {"case_id": cid, **case})
    return settings, list(cases.values())
