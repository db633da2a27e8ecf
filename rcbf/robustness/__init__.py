"""Robustness: unmodelled effects, remedies, cases, scenario files, sweeps, the RC-divergence prediction, reports."""
