"""A wider random search for a counterexample to viable-cbf's guarantee than the fixed-seed tests draw.

Random (not derandomized) hypothesis runs of the closed-loop property of tests/test_viable_cbf.py on the exact
linear plant: adversarial nominal inputs and disturbances, states anywhere in the declared safe set, bounds
+-2..24 V (asymmetric too), D up to half the bound, Ts 1-20 ms, theta_max 0.04-1.5 rad, lambda 1..1e4, longer
runs. A failure prints the falsifying example: pin it as an @example in tests/test_viable_cbf.py.

    .venv/bin/python bench/viable_cbf_search.py [N_EXAMPLES]
"""

from __future__ import annotations

import sys
from pathlib import Path

from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from viable_helpers import ADVERSARIES, adversary, disturbance, run_viable, safe_state  # noqa: E402

from rcbf.core.config import CBFParams, ConfigError, PlantParams  # noqa: E402
from rcbf.core.viable_cbf import ViableCBFFilter  # noqa: E402

N = int(sys.argv[1]) if len(sys.argv) > 1 else 300


@settings(max_examples=N, deadline=None, derandomize=False, database=None,
          suppress_health_check=list(HealthCheck))
@given(kind=st.sampled_from(ADVERSARIES), bound=st.floats(2.0, 24.0), asym=st.floats(0.5, 2.0),
       dfrac=st.floats(0.0, 0.5), dkind=st.sampled_from(["uniform", "sign", "plus", "minus"]),
       ts=st.floats(0.001, 0.02), lam=st.floats(0.0, 4.0).map(lambda e: 10.0**e), theta_max=st.floats(0.04, 1.5),
       wf=st.floats(-1.0, 1.0), tf=st.floats(0.0, 1.0), seed=st.integers(0, 2**31))
def search(kind, bound, asym, dfrac, dkind, ts, lam, theta_max, wf, tf, seed):
    D = dfrac * min(bound, bound * asym)
    try:
        flt = ViableCBFFilter(PlantParams(), ts, CBFParams(lambda_=lam, theta_max_rad=theta_max, u_min_V=-bound,
                                                           u_max_V=bound * asym, disturbance_bound_V=D))
    except ConfigError:
        assume(False)
    state = safe_state(flt, wf, tf)
    assume(state is not None)
    n = 600
    traj, m = run_viable(flt, adversary(kind, theta_max, seed), *state, n, disturbance(dkind, D, n, seed))
    assert m["qp_infeasible"] == 0 and m["qp_fallback"] == 0, (m["qp_infeasible"], m["qp_fallback"])
    assert m["max_violation_rad"] <= 1e-9, m["max_violation_rad"]


if __name__ == "__main__":
    search()
    print(f"no counterexample in {N} examples")
