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
    register_controller("pd-again", PDController.from_context, "the paper's PD under another name")
    register_backend("linear-again", lambda req: LinearBackend(req.plant, req.ts))
    try:
        assert main(["run", "--controller", "pd-again", "--backend", "linear-again", "--duration", "0.5",
                     "--json"]) == 0
        mine = json.loads(capsys.readouterr().out)
        assert main(["run", "--controller", "pd", "--duration", "0.5", "--json"]) == 0
        paper = json.loads(capsys.readouterr().out)
        assert mine["max_error_deg"] == paper["max_error_deg"] and mine["settings"]["backend"] == "linear-again"
    finally:
        CONTROLLERS._entries.pop("pd-again")
        BACKENDS._entries.pop("linear-again")
    assert set(FILTERS) == {"none", "cbf", "sampled-cbf", "viable-cbf", "flex-cbf"}
    assert isinstance(BackendRequest(), BackendRequest)
