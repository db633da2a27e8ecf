"""The compliant gear's design: the two-mass servo, an observer of the deflection, ``rc-flex`` and ``flex-cbf``.

It sits above the backends (its design model is derived from the MJCF's data, :mod:`rcbf.backends.mujoco.srv02`)
and registers its controller and filter here; the run builder imports it, so the names are known wherever runs
are described. The modules themselves are imported when a run uses them.
"""

from __future__ import annotations

from rcbf.core.context import Context
from rcbf.core.controllers import CONTROLLERS
from rcbf.core.filters import FILTERS
from rcbf.core.protocols import Controller, SafetyFilter


def _rc_flex(ctx: Context) -> Controller:
    from rcbf.flex.flex_rc import FlexRCController

    return FlexRCController(ctx)


def _flex_cbf(ctx: Context) -> SafetyFilter:
    from rcbf.flex.flex_cbf import FlexCBFFilter

    return FlexCBFFilter.from_context(ctx)


if "rc-flex" not in CONTROLLERS:
    CONTROLLERS.register("rc-flex", _rc_flex,
                         "PD + deflection feedback + reference feedforward + RC designed on the two-mass servo at "
                         "the declared stiffness (5 N m/rad if none), on an observer")
if "flex-cbf" not in FILTERS:
    FILTERS.register("flex-cbf", _flex_cbf, "load-angle CBF on the two-mass servo (declared stiffness, 5 N m/rad "
                     "if none) at an observer's estimate, with its error bound")
