"""The safety-filter registry: ``none``, the paper's ``cbf``, the between-samples ``sampled-cbf`` and ``viable-cbf``."""

from __future__ import annotations

import math
from collections.abc import Callable

from rcbf.core.context import Context
from rcbf.core.factories import made_with_context
from rcbf.core.protocols import SafetyFilter
from rcbf.core.registry import FILTER_GROUP, Registry


def _none(ctx: Context) -> None:
    return None


def _cbf(ctx: Context) -> SafetyFilter:
    from rcbf.core.cbf import CBFFilter

    return CBFFilter(ctx.model, ctx.cbf, extra=ctx.barriers)


def _sampled_cbf(ctx: Context) -> SafetyFilter:
    from rcbf.core.sampled_cbf import SampledCBFFilter

    return SampledCBFFilter(ctx.plant, ctx.ts, ctx.cbf, extra=ctx.barriers)


def _viable_cbf(ctx: Context) -> SafetyFilter:
    from rcbf.core.viable_cbf import ViableCBFFilter, measurement_from_effects

    effects = dict(ctx.effects)
    limit = effects.get("voltage_limit_V", math.inf)
    return ViableCBFFilter(ctx.plant, ctx.ts, ctx.cbf, extra=ctx.barriers,
                           measurement=measurement_from_effects(effects, ctx.delay_samples),
                           u_limit_V=float(limit) if limit is not None else math.inf)


# name -> factory called with the run's Context (None: no filter).
# Installed packages add filters through the `rcbf.filters` entry points (NAME = package.module:OBJECT).
FILTERS: Registry[Callable[[Context], SafetyFilter | None]] = Registry(
    "filter", "--filter", group=FILTER_GROUP, adapt=made_with_context("--filter", "filter"),
    forms="your own as FILE.py:NAME or package.module:NAME")
FILTERS.register("none", _none, "no filter: the nominal voltage is applied")
FILTERS.register("cbf", _cbf, "the paper's exponential-CBF QP (eq. 48) at the sample, over every barrier")
FILTERS.register("sampled-cbf", _sampled_cbf,
                 "the CBF QP plus the exact zero-order-hold prediction: |theta(t)| <= theta_max between samples too")
FILTERS.register("viable-cbf", _viable_cbf,
                 "sampled-cbf made feasible by construction under input bounds (viability rows), robust to the "
                 "declared disturbance bound, encoder, velocity estimate and delay")


def register_filter(name: str, factory: Callable[[Context], SafetyFilter | None], help: str = "") -> None:
    """Make a filter factory (called with the run's Context) available by ``name``."""
    FILTERS.register(name, factory, help)

