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


def test_read_recording_gives_back_the_signals_of_a_recording_the_test_makes(tmp_path):
    import numpy as np

    pd_run = rcbf.simulate(controller="pd", duration_s=0.5, reference="sine")
    rc_run = rcbf.simulate(controller="rc-cbf", duration_s=0.5, reference="sine")
    path = tmp_path / "two.rrd"
    rcbf.save_recording(path, [("/pd", pd_run), ("/rc-cbf", rc_run)])
    series = rcbf.read_recording(path)
    for prefix, traj in (("/pd", pd_run), ("/rc-cbf", rc_run)):
        for entity, values in (("signals/output", traj.y), ("signals/u", traj.u), ("signals/error", traj.e),
                               ("cbf/h_upper", traj.h_upper)):
            t, got = series[f"{prefix}/{entity}"]
            np.testing.assert_allclose(t, traj.t, rtol=0, atol=1e-9)  # sim_time is stored in whole ns
            np.testing.assert_array_equal(got, values)
    assert series["/rc-cbf/signals/u"].values.shape == (100,)
    assert not np.array_equal(series["/pd/signals/u"].values, series["/rc-cbf/signals/u"].values)
