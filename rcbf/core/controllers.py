"""The paper's controllers: PD and the plug-in RC (eq. 14) as building blocks, and as Controller implementations."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from rcbf.core.factories import made_with_context
from rcbf.core.protocols import Controller, Observation
from rcbf.core.registry import CONTROLLER_GROUP, Registry

if TYPE_CHECKING:
    from rcbf.core.context import Context
    from rcbf.core.design import RCDesign


class PD:
    """C(z) as a difference equation: u[k] = (b0 x[k] + b1 x[k-1] - a1 u[k-1]) / a0.

    For the paper's C(z) = Kp + Kd (1 - z^-1)/Ts this is u = Kp x + Kd (x[k] - x[k-1])/Ts, with zero initial
    state (the previous input at k = 0 is 0).
    """

    def __init__(self, design: RCDesign) -> None:
        num = np.atleast_1d(np.squeeze(design.C.num[0][0]))
        den = np.atleast_1d(np.squeeze(design.C.den[0][0]))
        if len(num) != 2 or len(den) != 2:
            raise ValueError("PD expects a first-order C(z)")
        a0 = float(den[0])
        self._b0, self._b1 = float(num[0]) / a0, float(num[1]) / a0
        self._a1 = float(den[1]) / a0
        self.reset()

    def reset(self) -> None:
        self._x_prev = 0.0
        self._u_prev = 0.0

    def step(self, x: float) -> float:
        """One sample: input x (rad), output voltage (V)."""
        u = self._b0 * x + self._b1 * self._x_prev - self._a1 * self._u_prev
        self._x_prev, self._u_prev = x, u
        return u


class PluginRC:
    """The plug-in repetitive controller of eq. 14, with zero initial memory.

    v = z^-nL L(z) e (a proper IIR filter), then the internal model with the z^nL absorbed:
    w[k] = sum_{j=-n..n} q_|j| (w[k - N + j] + v[k - N + nL + j]), and u_rc = w. Both delay lines hold the past
    N + n + nL samples; every index read is strictly in the past because N > n + nL (checked in the design).
    """

    def __init__(self, design: RCDesign) -> None:
        self._N = design.n_period
        self._n_L = design.n_L
        self._q_taps = [(j, design.q[abs(j)]) for j in range(-(len(design.q) - 1), len(design.q))]
        a0 = float(design.L_den[0])
        self._b = [float(c) / a0 for c in design.L_num]
        self._a = [float(c) / a0 for c in design.L_den[1:]]
        if len(self._b) != len(self._a) + 1:
            raise ValueError("z^-nL L(z) must have equal numerator and denominator orders")
        self._size = self._N + len(design.q) + self._n_L + 1
        self.reset()

    def reset(self) -> None:
        self._k = 0
        self._w = [0.0] * self._size
        self._v = [0.0] * self._size
        self._state = [0.0] * len(self._a)

    def _filter_L(self, e: float) -> float:
        """v = z^-nL L(z) e in transposed direct form II (state s, one multiply-add per coefficient)."""
        b, a, st = self._b, self._a, self._state
        v = b[0] * e + st[0]
        n = len(st)
        for i in range(n - 1):
            st[i] = st[i + 1] + b[i + 1] * e - a[i] * v
        st[n - 1] = b[n] * e - a[n - 1] * v
        return v

    def forget_last(self) -> None:
        """Zero the learning input v of the sample just stepped (the ``rc-freeze`` remedy).

        The internal model then repeats, one period later, only its own previous output at that sample.
        """
        if self._k > 0:
            self._v[(self._k - 1) % self._size] = 0.0

    def step(self, e: float) -> float:
        """One sample: tracking error e[k] in rad in, RC correction u_rc[k] in rad out."""
        k, N, size, n_L = self._k, self._N, self._size, self._n_L
        w_buf, v_buf = self._w, self._v
        w = 0.0
        for j, qj in self._q_taps:
            # Indices before k = 0 read the zero-initialised memory (they were never written).
            iw = k - N + j
            iv = iw + n_L
            if iw >= 0:
                w += qj * w_buf[iw % size]
            if iv >= 0:
                w += qj * v_buf[iv % size]
        v = self._filter_L(e)
        w_buf[k % size] = w
        v_buf[k % size] = v
        self._k = k + 1
        return w


class PDController:
    """The paper's PD as a :class:`~rcbf.core.protocols.Controller`: u_nom = C(z) e."""

    signals: tuple[str, ...] = ()

    def __init__(self, design: RCDesign) -> None:
        self.pd = PD(design)

    @classmethod
    def from_context(cls, ctx: Context) -> PDController:
        """Designed from the run's context (its C(z) from the PD gains and Ts)."""
        return cls(ctx.design)

    def reset(self) -> None:
        self.pd.reset()

    def step(self, obs: Observation) -> float:
        return self.pd.step(obs.e)


class RCController:
    """The paper's plug-in RC ahead of the PD (eq. 14): u_nom = C(z)[e + u_rc]; records ``u_rc`` (rad)."""

    signals: tuple[str, ...] = ("u_rc",)

    def __init__(self, design: RCDesign) -> None:
        self.pd = PD(design)
        self.rc = PluginRC(design)
        self.u_rc = 0.0

    @classmethod
    def from_context(cls, ctx: Context) -> RCController:
        """Designed from the run's context: Table 1 on its design model (and known delay, for ``delay-rc``)."""
        return cls(ctx.design)

    def reset(self) -> None:
        self.pd.reset()
        self.rc.reset()
        self.u_rc = 0.0

    def step(self, obs: Observation) -> float:
        e = obs.e
        u_rc = self.rc.step(e)
        self.u_rc = u_rc
        return self.pd.step(e + u_rc)


# The controller registry: name -> factory called with the run's Context. The paper's two are registered here;
# `register_controller` adds more. Names ending in "-cbf" are the paper's shorthands for a controller with
# the CBF filter (see CONTROLLER_ALIASES).
# Installed packages add controllers through the `rcbf.controllers` entry points (an entry point NAME =
# package.module:OBJECT makes `--controller NAME` what `--controller package.module:OBJECT` is).
CONTROLLER_ALIASES: dict[str, tuple[str, str]] = {"pd-cbf": ("pd", "cbf"), "rc-cbf": ("rc", "cbf"),
                                                "rc-flex-cbf": ("rc-flex", "flex-cbf")}
CONTROLLERS: Registry[Callable[[Context], Controller]] = Registry(
    "controller", "--controller", group=CONTROLLER_GROUP, adapt=made_with_context("--controller", "step"),
    aliases=CONTROLLER_ALIASES, forms="your own as FILE.py:NAME or package.module:NAME")
CONTROLLERS.register("pd", PDController.from_context, "the paper's PD, C(z) = Kp + Kd (1 - z^-1)/Ts")
CONTROLLERS.register("rc", RCController.from_context, "the paper's plug-in repetitive controller ahead of the PD")


def register_controller(name: str, factory: Callable[[Context], Controller], help: str = "") -> None:
    """Make ``factory`` (called with the run's :class:`~rcbf.core.context.Context`) available by ``name``."""
    CONTROLLERS.register(name, factory, help)

