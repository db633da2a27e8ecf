"""MuJoCo against the linear model in closed loop, every controller; model-file errors at the command line."""

import pytest

from rcbf.build import RunSpec
from rcbf.cli.main import main
from rcbf.core.config import Scenario
from rcbf.paper.compare import TARGET_RAD, compare_backends


def test_mujoco_and_linear_closed_loops_agree_for_every_controller():
    diffs, trajs = compare_backends(RunSpec(scenario=Scenario(duration_s=4.0)))
    for case in diffs.values():
        for c, d in case.items():
            assert d <= TARGET_RAD, c
    # The comparison is not vacuous: the runs move (RC overshoots past 2 rad after t = 2 s).
    assert abs(trajs[("mujoco", "no_disturbance", "rc")].theta).max() > 2.0


@pytest.mark.parametrize("content", [None, "<mujoco><worldbody>", "not xml at all"])
def test_missing_or_malformed_model_file_one_line_exit_2(tmp_path, capsys, content):
    model = tmp_path / "srv02.xml"
    if content is not None:
        model.write_text(content)
    trace = tmp_path / "t.csv"
    code = main(["run", "--backend", "mujoco", "--model", str(model), "--duration", "1", "--trace", str(trace)])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert str(model) in err or "model" in err.lower()
    assert not trace.exists()
