"""MuJoCo against the linear model in closed loop, every controller; model-file errors at the command line."""

import json

import pytest

from rcbf.builder import RunSpec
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


BACKLASH_RAD = 0.0087  # 0.5 deg of total play in the gear train


def test_compare_with_an_effect_shows_its_size_against_the_ideal_model(capsys):
    # With backlash the load may sit anywhere within the play relative to the gear, and the paper's reference
    # reverses twice per period, so the two shafts must part by a sizeable fraction of the play: far above the
    # nominal model's ~1e-11 rad (and its 1e-6 rad target).
    code = main(["compare", "--duration", "4", "--effect", f"backlash_rad={BACKLASH_RAD}", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    assert out["effects"] == {"backlash_rad": BACKLASH_RAD}
    for case in ("no_disturbance", "disturbance"):
        for c in ("rc", "rc-cbf", "pd", "pd-cbf"):
            assert out["max_abs_theta_diff_rad"][case][c] > 0.1 * BACKLASH_RAD > 100 * TARGET_RAD, (case, c)
    assert out["within_target"] is False


@pytest.mark.parametrize(("effect", "named"), [("bogus=1", "bogus"), ("backlash_rad", "NAME=VALUE"),
                                               ("backlash_rad=abc", "backlash_rad"),
                                               ("backlash_rad=-1", "backlash_rad")])
def test_compare_bad_effect_one_line_exit_2(capsys, effect, named):
    code = main(["compare", "--duration", "1", "--effect", effect])
    captured = capsys.readouterr()
    assert code == 2 and captured.out == ""
    assert len(captured.err.strip().splitlines()) == 1 and named in captured.err and "Traceback" not in captured.err
