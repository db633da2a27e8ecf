"""Shared fixtures (the paper's design, built once) and the fixed-seed hypothesis profile every test run uses."""

import os

# One BLAS thread in the test process and the processes it starts (CLI runs, sweep workers), set before numpy
# loads OpenBLAS. The tests' arrays are small; on 2 shared cores OpenBLAS's own threads only wait for each other:
# the hold property tests took 20-60x longer with its default thread count when another process used a core
# (tests/test_hold.py::test_omega_extremes_match_dense_reference: 55.7 s against 2.4 s with one thread, same load).
# A value the caller set is kept.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import signal  # noqa: E402

# Ctrl-C as at a terminal: a shell without job control starts background commands with SIGINT ignored, Python
# then keeps it ignored, and so do the processes the tests start, so the tests that send SIGINT to a run
# (test_recorder, test_reliability) saw it finish with status 0 instead of stopping with 130.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

from rcbf.core.config import ControllerParams, PlantParams  # noqa: E402
from rcbf.core.design import design_rc  # noqa: E402

# Property tests draw the same examples on every run (derandomized, no example database): a landing must not
# depend on a lucky draw. Wider random searches live in bench/ (bench/sampled_data_search.py).
settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
settings.load_profile("ci")


@pytest.fixture(scope="session")
def paper_design():
    return design_rc(PlantParams(), ControllerParams())
