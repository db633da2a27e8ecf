"""What controller and filter factories are built from: timing, the design model, the gains, the safe set."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from typing import TYPE_CHECKING

from rcbf.core.barriers import AffineBarrier, safe_set_barriers
from rcbf.core.config import PAPER_PERIOD, PAPER_TS, CBFParams, ControllerParams, PlantParams
from rcbf.core.plant import StateSpace, continuous_model

if TYPE_CHECKING:
    from rcbf.core.design import RCDesign


@dataclass(frozen=True)
class Context:
    """The run as a controller or a filter is designed for it.

    A factory registered for a controller or a filter, or a user's class whose ``__init__`` takes one argument,
    is called with this.

    Attributes
    ----------
    ts : control period Ts in s.
    period_s : reference period Tr in s.
    plant : the design model K/(s(tau s+1)) (the paper's identified plant by default; not the simulated one).
    gains : the paper's PD and RC gains (a user's controller may ignore them).
    cbf : the safe set and the CBF settings.
    barriers : extra affine barriers beyond |theta| <= theta_max (and |omega| <= omega_max).
    delay_samples : the loop's computation/actuation delay in control steps (known to its designer).
    design_delay_samples : the delay the RC design accounts for (the ``delay-rc`` remedy sets it).
    effects : the run's effects as (name, value) pairs (what a filter may know of its sensor and amplifier).
    """

    ts: float = PAPER_TS
    period_s: float = PAPER_PERIOD
    plant: PlantParams = field(default_factory=PlantParams)
    gains: ControllerParams = field(default_factory=ControllerParams)
    cbf: CBFParams = field(default_factory=CBFParams)
    barriers: tuple[AffineBarrier, ...] = ()
    delay_samples: int = 0
    design_delay_samples: int = 0
    effects: tuple[tuple[str, object], ...] = ()

    @property
    def model(self) -> StateSpace:
        """The continuous state space x' = A x + B u of the design model (x = [theta, omega])."""
        return continuous_model(self.plant)

    @property
    def safe_set(self) -> tuple[AffineBarrier, ...]:
        """Every barrier of the run: the position limits, the velocity limits if any, then ``barriers``."""
        return safe_set_barriers(self.cbf, self.barriers)

    @cached_property
    def design(self) -> RCDesign:
        """The paper's Table 1 design on the design model: C(z), Ps(z), L(z), Q (with the design delay if set)."""
        key = (self.plant, self.gains, self.ts, self.period_s, self.design_delay_samples)
        try:
            hash(key)
        except TypeError:  # e.g. Q given as a list through the API: designed afresh, not shared
            return _design.__wrapped__(*key)
        return _design(*key)


# A design takes about 30 ms (python-control's ZOH and minreal) and depends only on these five values: a sweep
# over the filter's parameters (10^4 cases of lambda x theta_max) checks and runs every case with one design.
DESIGN_CACHE_SIZE = 256


@lru_cache(maxsize=DESIGN_CACHE_SIZE)
def _design(plant: PlantParams, gains: ControllerParams, ts: float, period_s: float,
            design_delay_samples: int) -> RCDesign:
    """The design of :attr:`Context.design`, shared by every context with the same inputs (its arrays read-only)."""
    from rcbf.core.design import design_rc, plant_with_delay

    P = plant_with_delay(plant, ts, design_delay_samples) if design_delay_samples else None
    design = design_rc(plant, gains, ts, period_s, P=P)
    for array in (design.L_num, design.L_den):
        array.setflags(write=False)
    return design
