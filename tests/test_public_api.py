"""The public names of ``rcbf`` stay what ``__all__`` says, whatever was imported before."""

from __future__ import annotations

import pkgutil
import subprocess
import sys

import rcbf


def test_no_submodule_shadows_a_public_name():
    # Importing a submodule sets it as an attribute of the package: a module named like a public function
    # (rcbf/build.py beside rcbf.build) replaces the function once anything imports the module.
    submodules = {m.name for m in pkgutil.iter_modules(rcbf.__path__)}
    assert "core" in submodules  # the walk sees the package's folders
    assert not submodules & set(rcbf.__all__), submodules & set(rcbf.__all__)


def test_build_is_the_function_after_simulate_in_a_fresh_interpreter():
    # The user's steps from the issue, in a fresh interpreter (no test imported anything before them).
    code = (
        "import rcbf\n"
        "rcbf.simulate(controller='rc', duration_s=0.05)\n"
        "run = rcbf.build(rcbf.RunSpec(controller='rc', scenario=rcbf.Scenario(duration_s=0.05)))\n"
        "print(type(run).__name__, len(run.r))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["Run", "10"]  # 0.05 s at Ts = 5 ms
