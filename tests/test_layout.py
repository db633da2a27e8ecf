"""The layout's rules: every module imports on its own, only rcbf.cli prints or exits, nothing imports rcbf.cli,
and the registries are what the command line and the builder read."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

import rcbf
from rcbf.backends import BACKENDS, BackendRequest, register_backend
from rcbf.backends.linear import LinearBackend
from rcbf.cli.main import main
from rcbf.core.config import ConfigError, PlantParams
from rcbf.core.controllers import CONTROLLERS, PDController, register_controller
from rcbf.core.filters import FILTERS

PACKAGE = Path(rcbf.__file__).parent
MODULES = sorted(
    ".".join(p.relative_to(PACKAGE.parent).with_suffix("").parts).removesuffix(".__init__")
    for p in PACKAGE.rglob("*.py")
)
# Allowed exceptions to "only the command line prints or exits", each with its reason.
EXITS_ALLOWED = {
    ("rcbf.robustness.sweep", "_exit"): "a sweep worker ends its own process when the sweep's process is gone",
}


def _module_path(module: str) -> Path:
    base = PACKAGE.parent / module.replace(".", "/")
    return base / "__init__.py" if base.is_dir() else base.with_suffix(".py")


def _imports_at_import_time(tree: ast.Module) -> set[str]:
    """The rcbf modules a module's body imports when it runs (function bodies and TYPE_CHECKING blocks left out)."""
    found: set[str] = set()

    def visit(body: list[ast.stmt]) -> None:
        for node in body:
            if isinstance(node, ast.If):
                if "TYPE_CHECKING" in ast.unparse(node.test):
                    visit(node.orelse)
                else:
                    visit(node.body)
                    visit(node.orelse)
            elif isinstance(node, ast.Try):
                for block in (node.body, *(h.body for h in node.handlers), node.orelse, node.finalbody):
                    visit(block)
            elif isinstance(node, ast.Import):
                found.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                found.add(node.module)
                found.update(f"{node.module}.{a.name}" for a in node.names)  # a name may be a submodule

    visit(tree.body)
    return found & set(MODULES)


def test_no_import_cycle_between_modules():
    # The fast check of what the fresh-interpreter test below shows (that one is slow: an interpreter a module).
    graph = {m: _imports_at_import_time(ast.parse(_module_path(m).read_text())) - {m} for m in MODULES}
    assert "rcbf.core.config" in graph["rcbf.core.barriers"]  # the walk sees imports
    done: set[str] = set()

    def walk(module: str, path: list[str]) -> None:
        if module in path:
            raise AssertionError("import cycle: " + " -> ".join([*path[path.index(module):], module]))
        if module not in done:
            for dep in sorted(graph[module]):
                walk(dep, [*path, module])
            done.add(module)

    for module in MODULES:
        walk(module, [])


def test_every_module_imports():
    # In this process (modules imported before may hide an order dependence; the slow test below does not).
    import importlib

    for module in MODULES:
        importlib.import_module(module)


@pytest.mark.slow
def test_every_module_imports_on_its_own_in_a_fresh_interpreter():
    # One interpreter per module, so an import cycle cannot hide behind a module imported earlier.
    def load(module: str) -> tuple[str, int, str]:
        res = subprocess.run([sys.executable, "-c", f"import {module}"], capture_output=True, text=True)
        return module, res.returncode, res.stderr.strip().splitlines()[-1:] and res.stderr.strip().splitlines()[-1]

    with ThreadPoolExecutor(max_workers=4) as pool:
        failed = [(m, err) for m, code, err in pool.map(load, MODULES) if code != 0]
    assert len(MODULES) > 40 and not failed, failed


def _calls(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Name):
                yield f.id
            elif isinstance(f, ast.Attribute):
                yield f.attr


# rcbf.__main__ is the command line's entry point (python -m rcbf), a part of it in all but its folder.
@pytest.mark.parametrize("module", [m for m in MODULES if not m.startswith("rcbf.cli") and m != "rcbf.__main__"])
def test_only_the_command_line_prints_exits_or_is_imported_by_nobody(module):
    path = PACKAGE.parent / (module.replace(".", "/") + ("/__init__.py" if module.count(".") == 0 or
                                                        (PACKAGE.parent / module.replace(".", "/")).is_dir()
                                                        else ".py"))
    tree = ast.parse(path.read_text())
    for name in _calls(tree):
        if name in ("print", "exit", "_exit"):
            assert (module, name) in EXITS_ALLOWED, f"{module} calls {name}()"
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            assert not node.module.startswith("rcbf.cli"), f"{module} imports {node.module}"
        if isinstance(node, ast.Import):
            assert not any(a.name.startswith("rcbf.cli") for a in node.names), module


def test_importing_rcbf_loads_neither_mujoco_nor_rerun():
    code = "import rcbf, sys; rcbf.RunSpec; print(json.dumps(sorted(m for m in ('mujoco', 'rerun', 'control') " \
           "if m in sys.modules)))"
    res = subprocess.run([sys.executable, "-c", "import json; " + code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout) == []


def test_public_names():
    needed = {"simulate", "Controller", "SafetyFilter", "Backend", "LinearBackend", "MujocoBackend", "CBFFilter",
              "SampledCBFFilter", "AffineBarrier", "Trajectory", "compute_metrics", "save_recording", "RunSpec"}
    assert needed <= set(rcbf.__all__)
    for name in rcbf.__all__:
        assert getattr(rcbf, name) is not None, name


def test_backend_choices_come_from_the_registry(capsys):
    assert main(["run", "--backend", "hardware"]) == 2
    err = capsys.readouterr().err
    assert all(name in err for name in BACKENDS)


def test_a_registered_controller_filter_and_backend_run_by_name(capsys):
    requests: list[BackendRequest] = []

    def linear_again(req: BackendRequest) -> LinearBackend:
        requests.append(req)
        return LinearBackend(req.plant, req.ts)

    register_controller("pd-again", PDController.from_context, "the paper's PD under another name")
    register_backend("linear-again", linear_again)
    try:
        assert main(["run", "--controller", "pd-again", "--backend", "linear-again", "--duration", "0.5",
                     "--json"]) == 0
        mine = json.loads(capsys.readouterr().out)
        assert main(["run", "--controller", "pd", "--duration", "0.5", "--json"]) == 0
        paper = json.loads(capsys.readouterr().out)
        assert mine["max_error_deg"] == paper["max_error_deg"] and mine["settings"]["backend"] == "linear-again"
        # The factory is given the run's plant and control period, the plant scaled by a K_scale effect.
        assert main(["run", "--backend", "linear-again", "--duration", "0.1", "--ts", "0.01", "--K", "2.0",
                     "--effect", "K_scale=1.5", "--json"]) == 0
        capsys.readouterr()
    finally:
        CONTROLLERS._entries.pop("pd-again")
        BACKENDS._entries.pop("linear-again")
    assert set(FILTERS) == {"none", "cbf", "sampled-cbf", "viable-cbf", "flex-cbf"}
    assert [(r.plant.K, r.plant.tau, r.ts) for r in requests] == [
        (PlantParams().K, PlantParams().tau, 0.005), (3.0, PlantParams().tau, 0.01)]


# The layers, lowest first: a module may import its own layer and those below, never one above (lazy imports
# inside functions included), so no arrow runs back up.
LAYERS = (
    ("rcbf.core",),
    ("rcbf.backends",),
    ("rcbf.parts", "rcbf.flex"),
    ("rcbf.builder", "rcbf.plugins"),
    ("rcbf.robustness", "rcbf.paper", "rcbf.calibration", "rcbf.views", "rcbf.gym"),
    ("rcbf.cli", "rcbf.__main__"),
)


def _layer(module: str) -> int | None:
    for i, prefixes in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return i
    return None


def test_no_import_runs_back_up_the_layers():
    assert _layer("rcbf.parts.effects") == 2 and _layer("rcbf.builder") == 3 and _layer("rcbf") is None
    up = []
    for module in MODULES:
        here = _layer(module)
        if here is None:
            continue
        for node in ast.walk(ast.parse(_module_path(module).read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            up += [(module, n) for n in names if (_layer(n) or 0) > here]
    assert not up, up


def test_a_backend_with_an_option_of_its_own_gets_it_and_refuses_a_bad_one(capsys):
    # A backend's options are its own: declared in its registry entry (flag, default, check), carried opaque by
    # RunSpec.backend_options, offered on the command line, checked by the backend, reported in the settings.
    from rcbf.backends import BackendOption, BackendType
    from rcbf.builder import RunSpec, simulate

    def gain(value: object) -> float:
        g = float(value)
        if not 0 < g < 10:
            raise ConfigError(f"--plant-gain must be > 0 and < 10 (got {value!r})")
        return g

    class Scaled(LinearBackend):
        def __init__(self, req: BackendRequest) -> None:
            super().__init__(req.plant, req.ts)
            self.gain = BACKENDS["scaled"].with_defaults(req.options)["plant_gain"]

        def step(self, u: float):
            return super().step(self.gain * u)

    register_backend("scaled", BackendType(Scaled, (BackendOption("plant_gain", "--plant-gain", 1.0, gain,
                                                                  "a factor on every command"),)))
    try:
        nominal = simulate(controller="pd", backend="scaled", duration_s=0.3)
        half = simulate(controller="pd", backend="scaled", plant_gain=0.5, duration_s=0.3)
        # The first command is the same in both (the same start); the linear plant at rest moves by half as much
        # over the first hold under half the voltage.
        step, step_half = nominal.theta[1] - nominal.theta[0], half.theta[1] - half.theta[0]
        assert step_half == pytest.approx(0.5 * step, rel=1e-9) and abs(step) > 1e-6
        assert half.meta["backend_options"] == {"plant_gain": 0.5} and half.meta["plant_gain"] == 0.5
        assert nominal.meta["plant_gain"] == 1.0  # the default, reported
        with pytest.raises(ConfigError, match=r"backend_options must be a mapping of option name to value"):
            RunSpec(backend="scaled", backend_options="plant_gain=2")
        with pytest.raises(ConfigError, match=r"--plant-gain must be > 0 and < 10 \(got 20\)"):
            RunSpec(backend="scaled", backend_options={"plant_gain": 20})
        with pytest.raises(ConfigError, match=r"--plant-gain is an option of --backend scaled, not of --backend "
                                              r"linear"):
            RunSpec(backend_options={"plant_gain": 2})
        assert RunSpec(backend="scaled", backend_options={"plant_gain": 2}).replace(backend="linear") \
            .backend_options == {}  # another backend: the options it does not take are not carried over
        assert main(["run", "--controller", "pd", "--backend", "scaled", "--plant-gain", "0.5", "--duration", "0.3",
                     "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["settings"]["plant_gain"] == 0.5
        assert main(["run", "--backend", "linear", "--plant-gain", "0.5", "--duration", "0.1"]) == 2
        assert capsys.readouterr().err.strip() == ("rcbf: error: --plant-gain is an option of --backend scaled, "
                                                   "not of --backend linear")
    finally:
        BACKENDS._entries.pop("scaled")
