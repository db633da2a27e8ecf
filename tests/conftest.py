"""Shared fixtures (the paper's design, built once) and the fixed-seed hypothesis profile every test run uses."""

import pytest
from hypothesis import settings

from rcbf.core.config import ControllerParams, PlantParams
from rcbf.core.design import design_rc

# Property tests draw the same examples on every run (derandomized, no example database): a landing must not
# depend on a lucky draw. Wider random searches live in bench/ (bench/sampled_data_search.py).
settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
settings.load_profile("ci")


@pytest.fixture(scope="session")
def paper_design():
    return design_rc(PlantParams(), ControllerParams())
