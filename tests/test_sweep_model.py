"""Sweep files take a model: ``[sweep].model``, an MJCF relative to the file (e.g. one from rcbf calibrate)."""

import pytest

from rcbf.backends.mujoco.srv02 import MODEL_PATH
from rcbf.calibration.params import write_model
from rcbf.core.config import ConfigError
from rcbf.robustness.cases import run_case
from rcbf.robustness.scenarios import expand, fingerprint

TOML = """[sweep]
backend = "{backend}"
model = "{model}"
controllers = ["pd"]
disturbance = "none"
duration_s = 1.0
[[grid]]
effects = {{ K_scale = [0.8] }}
"""


def _scenario(folder, model="twin/cal.xml", backend="mujoco"):
    path = folder / "sweep.toml"
    path.write_text(TOML.format(model=model, backend=backend))
    return path


def test_sweep_model_relative_to_the_file_runs_the_written_twin(tmp_path):
    # The twin has K_scale 0.8 written into its dcmotor; the shipped model with the K_scale effect 0.8 is the
    # same servo (torque per volt x 0.8, back-emf kept), so the two cases settle at the same sample
    # and the nominal case of the twin is not the shipped model's nominal.
    (tmp_path / "twin").mkdir()
    twin = write_model(tmp_path / "twin" / "cal.xml", MODEL_PATH, {"K_scale": 0.8})
    cases = expand(_scenario(tmp_path))
    assert {c["model_path"] for c in cases} == {str(twin.resolve())}
    nominal = next(c for c in cases if not c["effects"])
    row_twin = run_case(nominal)
    shipped = {**next(c for c in cases if c["effects"]), "model_path": str(MODEL_PATH)}
    row_effect = run_case(shipped)
    # (the paper reference's max error and peak voltage are set at t = 0; the settling time t_ss is the plant's)
    assert row_twin["t_ss_s"] == row_effect["t_ss_s"]
    row_ship = run_case({k: v for k, v in nominal.items() if k != "model_path"})
    assert row_ship["t_ss_s"] != row_twin["t_ss_s"]


def test_sweep_fingerprint_hashes_the_model_contents(tmp_path):
    (tmp_path / "twin").mkdir()
    write_model(tmp_path / "twin" / "cal.xml", MODEL_PATH, {"K_scale": 0.8})
    scenario = _scenario(tmp_path)
    before = fingerprint(expand(scenario))
    write_model(tmp_path / "twin" / "cal.xml", MODEL_PATH, {"K_scale": 0.9})  # same path, other contents
    assert fingerprint(expand(scenario)) != before


@pytest.mark.parametrize("model, backend, words", [
    ("missing.xml", "mujoco", "no such file"),
    ("twin/cal.xml", "linear", 'needs backend = "mujoco"'),
])
def test_sweep_bad_model_is_one_line(tmp_path, model, backend, words):
    (tmp_path / "twin").mkdir()
    write_model(tmp_path / "twin" / "cal.xml", MODEL_PATH, {"K_scale": 0.8})
    toml = _scenario(tmp_path, model, backend)
    if backend == "linear":
        toml.write_text(toml.read_text().replace("[[grid]]\neffects = { K_scale = [0.8] }\n", ""))
    with pytest.raises(ConfigError) as ex:
        expand(toml)
    assert "[sweep].model" in str(ex.value) and words in str(ex.value) and "\n" not in str(ex.value)
