"""Plug-ins of installed packages: entry points in ``rcbf.controllers``, ``rcbf.filters`` (and the ``rcbf.effects``
hook) reach the command line and scenario files, loaded only when their name is used.

The "installed package" is a folder with a module and a ``.dist-info`` (METADATA, entry_points.txt), put on the
path: what ``pip install`` leaves in site-packages, without a network or a build.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from rcbf.core.config import ConfigError
from rcbf.core.controllers import CONTROLLERS
from rcbf.core.filters import FILTERS
from rcbf.views.trace import read_trace_csv

PLUGIN = '''
"""A tiny rcbf plug-in package."""

IMPORTED = True


class MyP:
    """A proportional controller, u = 20 e (V, e in rad)."""

    def step(self, obs):
        return 20.0 * obs.e


def make_halve(ctx):
    """A filter of the context's design: half the nominal voltage."""
    return Halve(ctx.plant.K)


class Halve:
    def __init__(self, K):
        self.K = K

    def filter(self, u_nom, obs):
        return 0.5 * u_nom


class NotAController:
    pass
'''

REGISTERS = '''
from rcbf.core.controllers import PDController, register_controller

register_controller("selfreg", PDController.from_context, "the paper's PD, registered by the module on import")
'''

ENTRY_POINTS = """
[rcbf.controllers]
myp = rcbf_demo_plugin:MyP
selfreg = rcbf_demo_plugin.registers
broken = rcbf_demo_plugin_missing:Thing
notone = rcbf_demo_plugin:NotAController

[rcbf.filters]
halve = rcbf_demo_plugin:make_halve

[rcbf.effects]
demo_gain = rcbf_demo_plugin.effect:SPEC
other_name = rcbf_demo_plugin.effect:MISNAMED
"""

EFFECT = '''
from rcbf.core.stepper import Actuator
from rcbf.parts.effects import EffectSpec


class Gain(Actuator):
    def __init__(self, gain):
        self.gain = gain

    def apply(self, u):
        return self.gain * u


SPEC = EffectSpec("demo_gain", "-", 1.0, 0.9, "actuator", "a test's effect: the amplifier's gain off",
                  low=0.0, low_inclusive=False, high=10.0, high_reason="a test's bound", label="gain",
                  grows="both", stage=lambda value, inputs: Gain(float(value)))
MISNAMED = SPEC
'''


@pytest.fixture()
def site(tmp_path: Path) -> Path:
    """A folder holding the installed package ``rcbf-demo-plugin`` (module ``rcbf_demo_plugin``)."""
    root = tmp_path / "site"
    pkg = root / "rcbf_demo_plugin"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(PLUGIN)
    (pkg / "registers.py").write_text(REGISTERS)
    (pkg / "effect.py").write_text(EFFECT)
    info = root / "rcbf_demo_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: rcbf-demo-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(ENTRY_POINTS))
    return root


@pytest.fixture()
def installed(site: Path, monkeypatch):
    """The package on sys.path of this process; the registries forget it afterwards."""
    monkeypatch.syspath_prepend(str(site))
    before = [(reg, dict(reg._entries)) for reg in (CONTROLLERS, FILTERS)]
    for reg, _ in before:
        reg.refresh()
    yield site
    for reg, entries in before:
        reg._entries.clear()
        reg._entries.update(entries)
        reg.refresh()
    for name in [m for m in sys.modules if m.startswith("rcbf_demo_plugin")]:
        del sys.modules[name]


def _cli(site: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(site), os.environ.get("PYTHONPATH")]))}
    return subprocess.run([sys.executable, "-m", "rcbf", *args], capture_output=True, text=True, env=env,
                          timeout=300)


def test_an_installed_packages_controller_and_filter_run_by_name_from_the_cli(site, tmp_path):
    trace = tmp_path / "t.csv"
    res = _cli(site, "run", "--controller", "myp", "--filter", "halve", "--reference", "sine", "--duration", "0.5",
               "--trace", str(trace), "--json")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert (out["settings"]["controller"], out["settings"]["filter"]) == ("myp", "halve")
    tr = read_trace_csv(trace)
    assert len(tr["t"]) == 100 and np.ptp(tr["e"]) > 0.1  # 0.5 s at 5 ms; the sine moved the error
    np.testing.assert_array_equal(tr["u_nom"], 20.0 * tr["e"])  # the package's controller ran ...
    np.testing.assert_array_equal(tr["u"], 0.5 * tr["u_nom"])  # ... through the package's filter


def test_help_lists_an_installed_packages_names(installed, capsys):
    from rcbf.cli.main import main

    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    controller = text.split("--controller CONTROLLER ", 1)[1].split(" --filter FILTER ", 1)[0]
    flt = text.split(" --filter FILTER ", 1)[1].split(" --backend ", 1)[0]
    assert controller.startswith("pd, rc, ") and {"myp", "selfreg", "pd-cbf", "rc-cbf"} <= set(
        controller.replace(",", " ").split()), controller
    assert flt.startswith("none, cbf, sampled-cbf, ") and "halve," in flt, flt


def test_a_broken_entry_point_is_one_line_and_exit_2(installed, capsys):
    from rcbf.cli.main import main

    assert main(["run", "--controller", "broken", "--duration", "0.1"]) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "--controller broken" in lines[0] and "rcbf_demo_plugin_missing" in lines[0], err
    assert "Traceback" not in err and not out


def test_entry_points_are_imported_only_when_their_name_is_used(installed):
    assert "myp" in CONTROLLERS and "halve" in FILTERS  # listed from the metadata ...
    assert "rcbf_demo_plugin" not in sys.modules  # ... without importing the package
    from rcbf.builder import simulate

    traj = simulate(controller="myp", filter="halve", duration_s=0.1, reference="sine")
    assert "rcbf_demo_plugin" in sys.modules
    np.testing.assert_array_equal(traj.u, 0.5 * traj.u_nom)
    np.testing.assert_array_equal(traj.u_nom, 20.0 * traj.e)


def test_a_module_entry_point_registers_its_name_on_import(installed):
    assert "rcbf_demo_plugin.registers" not in sys.modules
    from rcbf.builder import simulate

    mine = simulate(controller="selfreg", duration_s=0.2)
    assert mine.meta["controller"] == "selfreg"
    np.testing.assert_array_equal(mine.u, simulate(controller="pd", duration_s=0.2).u)


def test_an_entry_point_without_step_is_refused_when_used(installed):
    from rcbf.builder import simulate

    with pytest.raises(ConfigError, match=r"--controller notone: .*step\(\)"):
        simulate(controller="notone", duration_s=0.1)


def test_a_scenario_file_takes_an_installed_packages_names(installed, tmp_path):
    from rcbf.robustness.scenarios import expand

    path = tmp_path / "s.toml"
    path.write_text('[sweep]\nbackend = "linear"\nduration_s = 0.5\ncontrollers = ["myp"]\nfilters = ["halve"]\n')
    cases = expand(path)
    assert [(c["controller"], c["filter"]) for c in cases] == [("myp", "halve")]


def test_an_installed_packages_effect_acts_from_the_cli_and_is_listed(site, tmp_path):
    trace = tmp_path / "t.csv"
    res = _cli(site, "run", "--controller", "pd", "--effect", "demo_gain=0.5", "--reference", "sine",
               "--duration", "0.3", "--trace", str(trace), "--json")
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["settings"]["effects"] == {"demo_gain": 0.5}
    tr = read_trace_csv(trace)
    assert np.ptp(tr["u"]) > 0.1
    # The package's stage halved every command on its way to the plant (u is what the plant received) ...
    np.testing.assert_array_equal(tr["u"], 0.5 * tr["u_nom"])
    # ... and the plant moved under u: the linear ZOH model driven by u reproduces theta.
    from rcbf.core.config import PlantParams
    from rcbf.core.plant import continuous_model, discretize_zoh

    d = discretize_zoh(continuous_model(PlantParams()), 0.005)
    x, theta = np.zeros(2), []
    for u in tr["u"]:
        theta.append(float(d.C[0] @ x))
        x = d.A @ x + d.B[:, 0] * u
    np.testing.assert_allclose(tr["y"], theta, atol=1e-12)
    listed = _cli(site, "effects")
    assert listed.returncode == 0 and "demo_gain" in listed.stdout, listed.stderr
    bad = _cli(site, "run", "--effect", "demo_gain=20", "--duration", "0.1")
    assert bad.returncode == 2 and "--effect demo_gain must be > 0 and <= 10 (a test's bound)" in bad.stderr
    misnamed = _cli(site, "run", "--effect", "other_name=2", "--duration", "0.1")
    assert misnamed.returncode == 2 and "other_name" in misnamed.stderr and "'demo_gain'" in misnamed.stderr
    assert len(misnamed.stderr.strip().splitlines()) == 1 and "Traceback" not in misnamed.stderr
