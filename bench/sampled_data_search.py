"""A wider random search than the test suite's for runs where sampled-cbf leaves the safe set.

Run: .venv/bin/python bench/sampled_data_search.py [--examples 500] [--seed N]
The same property as tests/test_sampled_data_property.py (controller, reference shape, amplitude beyond theta_max
included, period, lambda, and a declared disturbance bound acting as a real disturbance), but with fresh random
draws each run instead of the suite's fixed profile. A counterexample is printed in the form to pin as an
@example in the test file.
"""

from __future__ import annotations

import argparse

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rcbf.builder import simulate
from rcbf.core.metrics import compute_metrics
from rcbf.parts.remedies import paper_disturbance_peak_V

LINEAR_TOL_RAD = 1e-9


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--examples", type=int, default=500)
    ap.add_argument("--seed", type=int, default=None, help="hypothesis seed (default: a fresh one)")
    args = ap.parse_args()

    @settings(max_examples=args.examples, deadline=None, database=None, derandomize=False,
              suppress_health_check=list(HealthCheck))
    @given(controller=st.sampled_from(["rc", "pd"]),
           reference=st.sampled_from(["sine", "cosine", "triangle", "trapezoid", "smooth-square", "paper"]),
           amplitude=st.floats(0.1, 2.0), period=st.sampled_from([0.5, 1.0, 2.0, 4.0]),
           lam=st.floats(2.0, 800.0), D=st.sampled_from([0.0, 0.1, 0.44, 1.0]))
    def prop(controller, reference, amplitude, period, lam, D):
        traj = simulate(controller=controller, filter="sampled-cbf", reference=reference, amplitude_rad=amplitude,
                        period_s=period, duration_s=6.0, lambda_=lam, disturbance="paper",
                        disturbance_gain=D / paper_disturbance_peak_V(), disturbance_bound_V=D)
        m = compute_metrics(traj)
        assert m["qp_infeasible"] == 0 and m["max_violation_rad"] <= LINEAR_TOL_RAD, m

    if args.seed is not None:
        from hypothesis import seed

        prop = seed(args.seed)(prop)
    prop()
    print(f"no counterexample in {args.examples} examples")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
