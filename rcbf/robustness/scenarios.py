"""Scenario files: the TOML format of a sweep, its validation and its expansion into cases.

Scenario format (TOML, read with :mod:`tomllib`; the README's "Scenario files" has a complete example)::

    [sweep]
    name = "robustness"              # label for the progress bar and the summary (default: the file's stem)
    backend = "mujoco"               # mujoco (default) or linear
    reference = "paper"              # any rcbf reference kind except csv (default paper)
    disturbance = "paper"            # none or paper (default paper)
    duration_s = 20.0                # simulated time of each case, s (default 20)
    physics_dt_s = "auto"            # optional MuJoCo timestep, s, or auto (default: per case, see --physics-dt)
    dt_check = true                  # optional: each MuJoCo case checked at half its step (default true)
    model = "my-srv02.xml"           # optional MJCF (e.g. from rcbf calibrate), relative to this file; mujoco only
    controllers = ["pd", "pd-cbf", "rc", "rc-cbf"]   # default: all four; user code as "file.py:Name"
    filters = ["cbf"]                # optional: none, cbf, sampled-cbf or "file.py:Name"; default: as named
    remedies = ["none"]              # optional; every case is run with every remedy ("a+b" combines)
    seeds = [0]                      # optional; every case is run with every seed (noise realisations)
    params = { lambda = 65.0 }       # optional fixed parameters (names: rcbf.robustness.cases.PARAMETERS)

    [[grid]]                         # one block = the full factorial over the listed effects' and params' values
    effects = { delay_samples = [1, 2, 3] }
    [[grid]]
    params = { lambda = [30.0, 65.0, 130.0], theta_max = [1.0, 1.14] }
    controllers = ["rc-cbf"]         # optional per block: overrides [sweep] controllers / filters / remedies / seeds

    [[random]]                       # n seeded random effect sets
    n = 20
    seed = 1
    effects = { noise_rad = [0.0, 0.002], K_scale = [0.8, 1.2], velocity = ["diff", "observer"] }

Effect values are checked with :func:`rcbf.parts.effects.parse_effect`. In a grid, each listed value is
one level; the string ``"default"`` stands for the effect's default in :data:`rcbf.parts.effects.EFFECTS`.
In a random block a numeric ``[lo, hi]`` is drawn uniformly (whole numbers for integer effects, both ends
included) and a list of strings is a uniform choice. Effects set to their neutral value are dropped, so e.g.
``velocity = "true"`` is the nominal case. The nominal case (no effects, no grid parameters) is always included
once per controller x filter x remedy (with the first seed). Each effect set is crossed with every controller,
filter, remedy and seed of its block. A user controller or filter path, and the model, are relative to the
scenario file. The fingerprint hashes the model file's contents (the shipped MJCF's when none is given).
Every case gets a ``case_id``: the first 12 hex digits of a SHA-1 of its content, so the same case has the same
id in every expansion; duplicate cases are removed.

Every case is checked before any runs (its run description, its MuJoCo settings, the user code it names and
the constraints of its filter), so a bad value is found at once. A file that cannot be read or is not valid is
a :class:`rcbf.core.config.ConfigError` with a one-line message naming the file and, for a bad entry, the
offending key and what is allowed. :mod:`rcbf.robustness.sweep` runs the cases.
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

from rcbf.backends import BACKENDS
from rcbf.core.config import DISTURBANCES, REFERENCES, ConfigError
from rcbf.core.controllers import CONTROLLER_ALIASES, CONTROLLERS
from rcbf.core.filters import FILTERS
from rcbf.parts.effects import EFFECTS, parse_effect
from rcbf.parts.remedies import parse_remedy
from rcbf.plugins import is_reference
from rcbf.robustness.cases import PARAMETERS

SWEEP_KEYS = ("name", "backend", "reference", "disturbance", "duration_s", "physics_dt_s", "dt_check", "model",
              "controllers", "filters", "remedies", "seeds", "params")
BLOCK_OVERRIDES = ("controllers", "filters", "remedies", "seeds")
GRID_KEYS = ("effects", "params", *BLOCK_OVERRIDES)
RANDOM_KEYS = ("n", "seed", "effects", *BLOCK_OVERRIDES)
CASE_ID_DIGITS = 12  # 48 bits: collisions are negligible for sweeps of thousands of cases
# A sweep of more cases than this is refused before any work: expanding and checking 1e5 cases takes seconds
# and a few hundred MB; 4e6 took 48 s and 2.6 GB before the first case.
MAX_CASES = 100_000
DEFAULT_CONTROLLERS = ("pd", "pd-cbf", "rc", "rc-cbf")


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
    if "params" in content:
        content["params"] = sorted(content["params"].items())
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


def _resolve_ref(path: Path, ref: str) -> str:
    """A user-code reference with a relative file resolved against the scenario file's folder."""
    where, _, name = ref.rpartition(":")
    if where.endswith(".py") and not os.path.isabs(where):
        return f"{(path.parent / where).resolve()}:{name}"
    return ref


def _names_or_code(path: Path, where: str, value: object, allowed: tuple[str, ...]) -> list[str]:
    """A non-empty list of registered names or user code ("file.py:Name", resolved against the scenario file)."""
    if not isinstance(value, list) or not value:
        raise _fail(path, where, f"must be a non-empty list of {', '.join(allowed)} or \"file.py:Name\"")
    out = []
    for item in value:
        if isinstance(item, str) and is_reference(item):
            out.append(_resolve_ref(path, item))
        elif isinstance(item, str) and item in allowed:
            out.append(item)
        else:
            raise _fail(path, where, f"{item!r} is not one of {', '.join(allowed)} or \"file.py:Name\"")
    return list(dict.fromkeys(out))


def _controller_list(path: Path, where: str, value: object) -> list[str]:
    return _names_or_code(path, where, value, (*CONTROLLERS, *CONTROLLER_ALIASES))


def _filter_list(path: Path, where: str, value: object) -> list[str | None]:
    return list(_names_or_code(path, where, value, tuple(FILTERS)))


def _remedy_list(path: Path, where: str, value: object) -> list[str]:
    if not isinstance(value, list) or not value:
        raise _fail(path, where, "must be a non-empty list of remedies (none, or names joined by +)")
    for item in value:
        try:
            parse_remedy(item)
        except ConfigError as ex:
            raise _fail(path, where, str(ex).removeprefix("--remedy ")) from None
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


def _param_value(path: Path, where: str, name: str, value: object) -> float:
    if name not in PARAMETERS:
        raise _fail(path, where, f"unknown parameter {name!r}; allowed: {', '.join(PARAMETERS)}")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
        raise _fail(path, where, f"{name} must be a number in {PARAMETERS[name][1]} (got {value!r})")
    return float(value)


def _levels(path: Path, where: str, table: object, check: Callable) -> list[list[tuple[str, object]]]:
    if not isinstance(table, dict) or not table:
        raise _fail(path, where, "must be a non-empty table of name = [values]")
    levels = []
    for name, values in table.items():
        key = f"{where}.{name}"
        if not isinstance(values, list) or not values:
            raise _fail(path, key, "must be a non-empty list of values")
        levels.append([(name, check(path, key, name, v)) for v in values])
    return levels


def _random_sets(path: Path, where: str, block: dict) -> list[dict]:
    n, seed, effects = block.get("n"), block.get("seed", 0), block.get("effects")
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise _fail(path, f"{where}.n", f"must be a whole number >= 1 (got {n!r})")
    if n > MAX_CASES:
        raise _fail(path, f"{where}.n", f"at most {MAX_CASES} cases per sweep (got {n})")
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


def _read(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as ex:
        raise ConfigError(f"sweep FILE {path}: cannot read ({ex.strerror})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as ex:
        raise ConfigError(f"{path}: not a UTF-8 text file (byte {ex.start}); a scenario is TOML text") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as ex:
        raise ConfigError(f"{path}: not valid TOML: {ex}") from None
    if not doc:
        raise ConfigError(f"{path}: the file is empty; a scenario needs at least a [sweep] table "
                          "(see the README's \"Scenario files\")")
    return doc


def _grid_size(block: dict) -> int:
    """The number of effect/parameter sets of a [[grid]] block, from its lists' lengths alone (1 per non-list)."""
    return math.prod(len(v) if isinstance(v, list) else 1
                     for table in (block.get("effects"), block.get("params")) if isinstance(table, dict)
                     for v in table.values())


def _check_size(path: Path, where: str, n_cases: int) -> None:
    if n_cases > MAX_CASES:
        raise _fail(path, where, f"the sweep would have more than {MAX_CASES} cases ({n_cases:.3g} so far); "
                    "split it into several files")


Block = tuple[dict, dict, list, list, list, list]  # effects, params, controllers, filters, remedies, seeds


def _model_path(path: Path, value: object, backend: str) -> str:
    """``[sweep].model``: an MJCF file relative to the scenario file, that loads; only for the mujoco backend."""
    from rcbf.backends.mujoco.backend import _load_spec  # the one home of the model's error messages

    if not isinstance(value, str) or not value:
        raise _fail(path, "[sweep].model", f"must be the path of an MJCF file (got {value!r})")
    if backend != "mujoco":
        raise _fail(path, "[sweep].model", "is a MuJoCo model; it needs backend = \"mujoco\"")
    model = Path(value) if os.path.isabs(value) else (path.parent / value).resolve()
    if not model.is_file():
        raise _fail(path, "[sweep].model", f"no such file {str(model)!r}")
    try:
        _load_spec(model)
    except ConfigError as ex:
        raise _fail(path, "[sweep].model", str(ex)) from None
    return str(model)


def load_scenario(path: str | os.PathLike) -> tuple[dict, list[Block]]:
    """Parse and validate a scenario file.

    Returns
    -------
    (settings, blocks)
        settings: the checked ``[sweep]`` table with defaults filled in; blocks: one
        (effects, params, controllers, filters, remedies, seeds) per effect/parameter set, in file order.
    """
    path = Path(path)
    doc = _read(path)
    _check_keys(path, "top level", doc, ("sweep", "grid", "random"))
    sw = _check_keys(path, "[sweep]", doc.get("sweep", {}), SWEEP_KEYS)
    settings = {
        "name": sw.get("name", path.stem),
        "backend": sw.get("backend", "mujoco"),
        "reference": sw.get("reference", "paper"),
        "disturbance": sw.get("disturbance", "paper"),
        "duration_s": sw.get("duration_s", 20.0),
    }
    if not isinstance(settings["name"], str):
        raise _fail(path, "[sweep].name", "must be a string")
    for key, allowed in (("backend", tuple(BACKENDS)), ("reference", tuple(r for r in REFERENCES if r != "csv")),
                         ("disturbance", DISTURBANCES)):
        if settings[key] not in allowed:
            raise _fail(path, f"[sweep].{key}",
                        f"must be one of {', '.join(allowed)} (got {settings[key]!r})")
    if "physics_dt_s" in sw and not BACKENDS[settings["backend"]].option("physics_dt_s"):
        raise _fail(path, "[sweep].physics_dt_s", f"is an option of backend mujoco, not of {settings['backend']!r}")
    if sw.get("physics_dt_s") == "auto":
        settings["physics_dt_s"] = "auto"
    if "dt_check" in sw:
        if not isinstance(sw["dt_check"], bool):
            raise _fail(path, "[sweep].dt_check", f"must be true or false (got {sw['dt_check']!r})")
        settings["dt_check"] = sw["dt_check"]
    for key in ("duration_s", "physics_dt_s"):
        if key in sw and settings.get(key) != "auto":
            v = sw[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                allowed = "auto or a finite number > 0 s" if key == "physics_dt_s" else "a finite number > 0 s"
                raise _fail(path, f"[sweep].{key}", f"must be {allowed} (got {v!r})")
            settings[key] = float(v)
    if "model" in sw:
        settings["model_path"] = _model_path(path, sw["model"], settings["backend"])
    fixed = {}
    if "params" in sw:
        fixed = {name: _param_value(path, f"[sweep].params.{name}", name, v)
                 for name, v in _check_keys(path, "[sweep].params", sw["params"], PARAMETERS).items()}
    settings["params"] = fixed
    default = {
        "controllers": _controller_list(path, "[sweep].controllers",
                                        sw.get("controllers", list(DEFAULT_CONTROLLERS))),
        "filters": _filter_list(path, "[sweep].filters", sw["filters"]) if "filters" in sw else [None],
        "remedies": _remedy_list(path, "[sweep].remedies", sw.get("remedies", ["none"])),
        "seeds": _seed_list(path, "[sweep].seeds", sw.get("seeds", [0])),
    }
    blocks: list[Block] = [({}, {}, default["controllers"], default["filters"], default["remedies"],
                            default["seeds"][:1])]
    n_cases = len(default["controllers"]) * len(default["filters"]) * len(default["remedies"])
    for kind, keys in (("grid", GRID_KEYS), ("random", RANDOM_KEYS)):
        tables = doc.get(kind, [])
        if not isinstance(tables, list):
            raise _fail(path, kind, f"must be written [[{kind}]] (an array of tables)")
        for i, block in enumerate(tables):
            where = f"[[{kind}]] #{i + 1}"
            _check_keys(path, where, block, keys)
            ctrls = _controller_list(path, f"{where}.controllers", block["controllers"]) \
                if "controllers" in block else default["controllers"]
            filters = _filter_list(path, f"{where}.filters", block["filters"]) \
                if "filters" in block else default["filters"]
            rems = _remedy_list(path, f"{where}.remedies", block["remedies"]) \
                if "remedies" in block else default["remedies"]
            seeds = _seed_list(path, f"{where}.seeds", block["seeds"]) \
                if "seeds" in block else default["seeds"]
            per_set = len(ctrls) * len(filters) * len(rems) * len(seeds)
            if kind == "grid":
                if "effects" not in block and "params" not in block:
                    raise _fail(path, where, "needs effects = {...} or params = {...}")
                # counted from the lists' lengths before a value is checked or a case is made
                n_cases += _grid_size(block) * per_set
                _check_size(path, where, n_cases)
                e_levels = _levels(path, f"{where}.effects", block["effects"], _effect_value) \
                    if "effects" in block else []
                p_levels = _levels(path, f"{where}.params", block["params"], _param_value) \
                    if "params" in block else []
                sets = [(dict(e), dict(p)) for e, p in itertools.product(
                    itertools.product(*e_levels), itertools.product(*p_levels))]
            else:
                n = block.get("n")
                if isinstance(n, int) and not isinstance(n, bool):  # anything else: _random_sets says what n is
                    n_cases += max(n, 0) * per_set
                    _check_size(path, where, n_cases)
                sets = [(e, {}) for e in _random_sets(path, where, block)]
            for effects, params in sets:
                effects = _drop_neutral(effects)
                edits = BACKENDS[settings["backend"]].effects
                for name in effects:
                    if EFFECTS[name].where == "model" and name not in edits:
                        takers = " or ".join(f'"{b}"' for b in BACKENDS.names() if name in BACKENDS[b].effects)
                        raise _fail(path, f"{where}.effects.{name}",
                                    f"acts on the multibody model; it needs backend = {takers}")
                blocks.append((effects, params, ctrls, filters, rems, seeds))
    return settings, blocks


def expand(path: str | os.PathLike) -> list[dict]:
    """Expand a scenario file into cases for :func:`rcbf.robustness.cases.run_case`, each with a stable id.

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


Progress = Callable[[str, int, int], None]  # (what is being done, how many done, of how many)
PROGRESS_EVERY = 100  # cases between two calls of a progress callback (checking one takes about 1 ms)


def expand_settings(path: str | os.PathLike, progress: Progress | None = None) -> tuple[dict, list[dict]]:
    """The checked ``[sweep]`` settings and the cases of a scenario file (see :func:`expand`), each validated.

    ``progress("expanding" or "checking", done, total)`` is called every PROGRESS_EVERY cases (and at the end
    of each stage), for a sweep of many cases.
    """
    settings, blocks = load_scenario(path)
    common = {k: settings[k] for k in ("backend", "reference", "disturbance", "duration_s", "physics_dt_s",
                                       "dt_check", "model_path") if k in settings}
    cases: dict[str, dict] = {}
    total = sum(len(b[2]) * len(b[3]) * len(b[4]) * len(b[5]) for b in blocks)
    done = 0
    if progress is not None:
        progress("expanding", 0, total)
    for effects, params, ctrls, filters, rems, seeds in blocks:
        for controller, flt, remedy, seed in itertools.product(ctrls, filters, rems, seeds):
            done += 1
            if progress is not None and done % PROGRESS_EVERY == 0:
                progress("expanding", done, total)
            case = {"controller": controller, "effects": dict(sorted(effects.items())), "remedy": remedy,
                    "seed": seed, **common}
            if flt is not None:
                case["filter"] = flt
            merged = {**settings["params"], **params}
            if merged:
                case["params"] = dict(sorted(merged.items()))
            cid = case_id(case)
            cases.setdefault(cid, {"case_id": cid, **case})
    if progress is not None:
        progress("expanding", total, total)
    validate_cases(Path(path), list(cases.values()), progress)
    return settings, list(cases.values())


def validate_cases(path: Path, cases: list[dict], progress: Progress | None = None) -> None:
    """Check every case as its run would, before any runs: a bad case is a one-line ConfigError naming it.

    Each case's run description and MuJoCo settings are checked; each distinct controller, filter and
    parameter combination is built once (user code imported, the filter's constraints derived; the RC design,
    the slow part, is shared by every case with the same plant, gains and period). ``progress("checking",
    done, total)`` is called every PROGRESS_EVERY cases and at the end.
    """
    if progress is not None:  # before the imports below (seconds, the first time): a big sweep says so at once
        progress("checking", 0, len(cases))
    from rcbf.backends import backend_type
    from rcbf.builder import build_parts
    from rcbf.robustness.cases import case_spec

    built: set[str] = set()
    for i, case in enumerate(cases):
        if progress is not None and i and i % PROGRESS_EVERY == 0:
            progress("checking", i, len(cases))
        try:
            spec = case_spec(case)
            backend_type(spec.backend).check_request(spec.backend_request())  # e.g. MuJoCo's step against the effects
            key = json.dumps([case["controller"], case.get("filter"), case.get("params", {}), case["remedy"],
                              case.get("effects", {}).get("delay_samples", 0)], sort_keys=True, default=str)
            if key not in built:
                build_parts(spec)
                _check_params_reach(case, spec)
                built.add(key)
        except ConfigError as ex:
            raise ConfigError(f"{path}: case {case['case_id']} ({_describe(case)}): {ex}") from None
    if progress is not None:
        progress("checking", len(cases), len(cases))


# The parameters a run's parts read from the context (rcbf.core.context.Context): the controller's gains, the
# filter's barrier settings. theta_max is left out: it is the safe set every case's metrics measure.
CONTROLLER_PARAMS = ("kp", "kd")
FILTER_PARAMS = ("lambda", "omega_max", "lambda_omega", "u_min", "u_max", "disturbance_bound")


def _check_params_reach(case: dict, spec) -> None:
    """Refuse a parameter that the case's controller or filter would never see (rows identical, no warning):
    a gain for user code that does not take the context, a barrier setting for a run without a filter or with user
    code that does not take it."""
    from rcbf.core.factories import _takes_context
    from rcbf.plugins import is_reference, load_reference

    def reads_context(ref: object, flag: str) -> bool:
        if not (isinstance(ref, str) and is_reference(ref)):
            return True  # rcbf's own and registered parts are built from the context
        obj = load_reference(ref, flag)
        method = "step" if flag == "--controller" else "filter"
        if not isinstance(obj, type) and callable(getattr(obj, method, None)):
            return False  # an instance: made before, without this case's context
        try:
            return _takes_context(obj)
        except TypeError:  # a factory that cannot be called: building it has said so already
            return True

    params = case.get("params", {})
    ctrl = [p for p in CONTROLLER_PARAMS if p in params]
    if ctrl and not reads_context(case["controller"], "--controller"):
        raise ConfigError(f"params {', '.join(ctrl)} would not reach the controller: it is made without the "
                          "context; take it in the constructor (ctx.gains.kp, ctx.gains.kd) or drop the parameter")
    flt = [p for p in FILTER_PARAMS if p in params]
    if flt and spec.filter_name == "none":
        raise ConfigError(f"params {', '.join(flt)} set the safety filter, and this case has none; give a filter "
                          "or drop the parameter")
    if flt and not reads_context(spec.filter if spec.filter is not None else spec.filter_name, "--filter"):
        raise ConfigError(f"params {', '.join(flt)} would not reach the filter: it is made without the context; "
                          "take it in the constructor (ctx.cbf) or drop the parameter")


def _describe(case: dict) -> str:
    parts = [case["controller"]]
    if case.get("filter"):
        parts.append(f"filter {case['filter']}")
    parts += [f"{k}={v}" for k, v in {**case.get("effects", {}), **case.get("params", {})}.items()]
    if case.get("remedy", "none") != "none":
        parts.append(f"remedy {case['remedy']}")
    return ", ".join(parts)


def user_files(cases: list[dict]) -> list[str]:
    """The files of the user code the cases name (controllers and filters), each once, in a stable order.

    ``FILE.py:NAME`` gives the file; ``package.module:NAME`` the module's source as Python finds it (nothing
    when it has none, e.g. a compiled extension or a namespace package).
    """
    import importlib.util

    files: dict[str, None] = {}
    refs = {ref for c in cases for ref in (c["controller"], c.get("filter")) if is_reference(ref)}
    for ref in sorted(refs):
        where = ref.rpartition(":")[0]
        if where.endswith(".py") or os.sep in where or "/" in where:
            files[os.path.abspath(where)] = None
            continue
        try:
            origin = getattr(importlib.util.find_spec(where), "origin", None)
        except (ImportError, ValueError):
            origin = None
        if origin and os.path.isfile(origin):
            files[origin] = None
    return list(files)


def fingerprint(cases: list[dict]) -> str:
    """What a results file was computed from: the set of case ids, rcbf's version, each MJCF's contents and the
    contents of the user code the cases name (:func:`user_files`: editing a controller makes it another sweep).

    A results file is resumed only by a sweep of the same fingerprint (see :mod:`rcbf.robustness.sweep`).
    """
    from rcbf import __version__
    from rcbf.backends.mujoco.srv02 import MODEL_PATH

    h = hashlib.sha1()
    for cid in sorted(c["case_id"] for c in cases):
        h.update(cid.encode())
    h.update(__version__.encode())
    for model in sorted({str(c.get("model_path", MODEL_PATH)) for c in cases} or {str(MODEL_PATH)}):
        try:
            h.update(Path(model).read_bytes())
        except OSError:
            h.update(b"no model")
    for path in user_files(cases):
        h.update(path.encode("utf-8", "surrogateescape"))
        try:
            with open(path, "rb") as f:
                h.update(hashlib.sha1(f.read()).digest())
        except OSError as ex:
            raise ConfigError(f"{path}: cannot read the user code a case names ({ex.strerror})") from None
    return h.hexdigest()[:CASE_ID_DIGITS]
