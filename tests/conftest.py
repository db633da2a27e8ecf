"""Shared fixtures: the paper's design, built once."""

import pytest

from rcbf.core.config import ControllerParams, PlantParams
from rcbf.core.design import design_rc


@pytest.fixture(scope="session")
def paper_design():
    return design_rc(PlantParams(), ControllerParams())
